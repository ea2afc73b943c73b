"""Resources of a long-lived host: memory over many runs, many instances at once, threads.

* ``slow``: a master reused for 1000 short runs (each run after the first resets every instance,
  fmi2Reset / fmi3Reset) grows the resident set (``VmRSS`` of /proc/self/status, what the kernel
  charges the process, not Python's own allocations) by less than 2 MB after a warm-up, and
  gives the same rows every time. (Before a fix of December 2026 an FMI 2.0 master grew by 2.3 MB
  here: each fmi2Reset drops the model, which pythonfmu makes anew, and the model, the front
  binary's handles and each run's plan were in reference cycles that only Python's full
  collection frees; now +0.4 MB, and +0.7 MB on FMI 3.0.) 1000 masters made and closed one after another (instantiate,
  run, free) do too on FMI 3.0; on FMI 2.0 pythonfmu 0.7's binary keeps about 0.5 kB per
  instantiation (its class lookup never releases the list of the class's bases nor the texts it
  reads from it; 1.2 kB before the FMUs' entry scripts gave it a stand-in with the fewest
  bases), which the bound of that test allows and names.
* ``slow``: 200 masters made from the ``.fmu`` files (not extracted folders) share one extraction
  per file (:func:`cosim.engine.fmufile.acquire_extraction`), so they grow the resident set no
  more than masters over folders do, and leave no extraction behind.
* Instances leave ``sys.path`` as they found it: the FMU binaries take the entry of an
  instance's resources folder out again when it is freed (pythonfmu adds one per instance).
* ``slow``: 50 instances alive in one process (25 closed loops), freed in random order (the seed
  is printed): each loop's rows equal those of the same loop run alone, and the process then
  runs a loop as before.
* Two threads stepping loops of their own at the same time give the rows each gives when run
  alone, bit for bit.
* The per-thread master cache of :mod:`cosim.experiments.tasks`: two threads get masters of
  their own, a thread reuses its own.

Every body runs in a fresh interpreter (``in_child``): the memory figures are that process's
alone, and a crash fails one test only.
"""
from __future__ import annotations

import json
import random
import threading

import pytest

from childproc import run_body

#: Resident-set growth allowed over the measured cycles, after the warm-up.
MAX_GROWTH_MB = 2.0
CYCLES = 1000
#: Cycles before the measurement. A reused master's resident set settles in a few hundred runs: over
#: 1000 runs after 50, +3.3 MB in three tries; after 200, +2.4 MB (one step, flat afterwards) in two
#: tries of nine and +0.02 to 0.05 MB in the others. Hence 400.
WARMUP_RUNS = 400
WARMUP_MASTERS = 50
#: pythonfmu 0.7's FMI 2.0 binary: bytes it keeps per instantiation (module docstring); 1 kB per
#: instance, two instances per cycle. Each instantiation re-runs the FMU's entry script and leaves,
#: owned by nothing, a list of the bases of the class that run defines and a text per base. For our
#: slave classes (seven bases) that was 19 blocks of Python's allocator, 1.24 kB of resident memory
#: per instantiation of the plant alone (December 2026); with the entry script's stand-in (four
#: bases, cosim/fmi/export.py) 12.8 blocks, 0.55 kB. fmi2Reset does not look the class up again,
#: hence a reused master's constant memory.
PYTHONFMU2_PER_INSTANCE = 1024
#: Short runs: 10 communication steps of 1 ms.
RUN = (0.01, 1e-3)
#: The runs of the many-instances test: long enough for the payloads to move the arms apart.
LOOP_RUN = (0.2, 1e-3)
INSTANCES = 50


def in_child(body: str, *args, timeout=1800):
    """Run ``body(*args)`` of this module in a new interpreter; return its last stdout line as JSON."""
    out = run_body(__file__, body, *args, timeout=timeout)
    print(out.strip())
    return json.loads(out.strip().splitlines()[-1])


# ------------------------------------------------------------- child side
def _rss() -> int:
    """The resident set size of this process in bytes (VmRSS)."""
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("no VmRSS in /proc/self/status")


def _extracted_system(fmu_dir: str, parameters=None):
    """The nominal composite loop over FMUs extracted once (folders used in place), and the folders."""
    from cosim.engine import System
    from cosim.engine.fmufile import extract_fmu
    from cosim.experiments.runs import loop_system

    system = loop_system("nominal", "composite", fmu_dir)
    folders = {name: extract_fmu(path, name) for name, path in system.components.items()}
    merged = {**system.parameters, **(parameters or {})}
    return System(components=folders, connections=system.connections, parameters=merged), folders


def _bits(result) -> str:
    """Every number of a result array, as its bytes."""
    return result.tobytes()


def _cycles(fmu_dir: str, cycles: int, warmup: int, fresh: bool):
    """``cycles`` short runs after ``warmup``: one master reused (``fresh`` False) or one per run."""
    import gc
    import shutil
    import sys

    from cosim.engine import Master

    system, folders = _extracted_system(fmu_dir)
    master = None if fresh else Master(system)

    def cycle():
        if fresh:
            with Master(system) as m:
                return m.run(*RUN)
        return master.run(*RUN)

    first = _bits(cycle())
    for _ in range(warmup - 1):
        cycle()
    gc.collect()
    path_before, before = len(sys.path), _rss()
    same, marks = True, []
    for k in range(cycles):
        same &= _bits(cycle()) == first
        if (k + 1) % max(1, cycles // 10) == 0:
            marks.append(round((_rss() - before) / 2 ** 20, 2))
    gc.collect()
    after, path_after = _rss(), len(sys.path)
    if master is not None:
        master.close()
    for folder in folders.values():
        shutil.rmtree(folder, ignore_errors=True)
    print(json.dumps({"before": before, "after": after, "same": same, "path_before": path_before,
                      "path_after": path_after, "tenths": marks}))


def _masters_from_files(fmu_dir: str, masters: int, warmup: int):
    """``masters`` masters made from the ``.fmu`` files (not folders), run and closed, after ``warmup``."""
    import gc
    import os
    import tempfile

    from cosim.engine import Master
    from cosim.experiments.runs import loop_system

    system = loop_system("nominal", "composite", fmu_dir)

    def cycle():
        with Master(system) as m:
            return _bits(m.run(*RUN))

    first = cycle()
    for _ in range(warmup - 1):
        cycle()
    gc.collect()
    before, same = _rss(), True
    for _ in range(masters):
        same &= cycle() == first
    gc.collect()
    print(json.dumps({"before": before, "after": _rss(), "same": same,
                      "left": os.listdir(tempfile.gettempdir())}))


def _many_instances(fmu_dir: str, robots: int, seed: int):
    """``robots`` closed loops in one master, freed in an order drawn with ``seed``."""
    import shutil
    import sys

    from cosim.engine import Master, System

    system, folders = _extracted_system(fmu_dir)
    path_before = len(sys.path)

    def payload(i):
        return 1.5 + 0.05 * i

    alone = []
    for i in (0, robots - 1):
        with Master(System(components=folders, connections=system.connections,
                           parameters={**system.parameters, "plant.m[2]": payload(i)})) as m:
            alone.append(m.run(*LOOP_RUN))
    components, connections, parameters = {}, [], {}
    for i in range(robots):
        rename = {"plant": f"plant{i}", "ctrl": f"ctrl{i}"}
        components.update({rename[name]: folder for name, folder in folders.items()})
        connections += [(rename[a], va, rename[b], vb) for a, va, b, vb in system.connections]
        parameters.update({f"{rename[name.split('.', 1)[0]]}.{name.split('.', 1)[1]}": value
                           for name, value in system.parameters.items()})
        parameters[f"plant{i}.m[2]"] = payload(i)
    master = Master(System(components=components, connections=connections, parameters=parameters))
    assert len(master.instances) == 2 * robots
    together = master.run(*LOOP_RUN)
    columns = ("time", "plant.q[1]", "plant.q[2]", "ctrl.tau[1]")
    equal = []
    for i, reference in zip((0, robots - 1), alone):
        ours = {c: c.replace("plant.", f"plant{i}.").replace("ctrl.", f"ctrl{i}.") for c in columns}
        equal.append(all(together[ours[c]].tobytes() == reference[c].tobytes() for c in columns))
    # the loops differ (their payloads), so equality says each kept its own state
    differ = alone[0]["plant.q[2]"].tobytes() != alone[1]["plant.q[2]"].tobytes()
    order = list(master.instances)
    random.Random(seed).shuffle(order)
    for name in order:
        master.instances[name].free(terminate=True)
    freed = all(inst.state == "freed" for inst in master.instances.values())
    master.close()
    with Master(system) as m:
        again = m.run(*LOOP_RUN)
    with Master(System(components=folders, connections=system.connections,
                       parameters={**system.parameters, "plant.m[2]": payload(0)})) as m:
        again_0 = m.run(*LOOP_RUN)
    path_after = len(sys.path)
    for folder in folders.values():
        shutil.rmtree(folder, ignore_errors=True)
    print(json.dumps({"equal": equal, "differ": differ, "freed": freed, "order": order[:6],
                      "again_ok": bool(len(again) == len(together)),
                      "again_same": _bits(again_0) == _bits(alone[0]),
                      "path_before": path_before, "path_after": path_after}))


def _threads(fmu_dir: str, steps: int):
    """Two loops (different payloads) run alone, then at the same time in two threads."""
    import shutil

    from cosim.engine import Master

    payloads = (2.3, 1.4)
    systems = [_extracted_system(fmu_dir, {"plant.m[2]": m}) for m in payloads]
    stop = steps * RUN[1]
    serial = []
    for system, _ in systems:
        with Master(system) as m:
            serial.append(_bits(m.run(stop, RUN[1])))
    masters = [Master(system) for system, _ in systems]
    results, errors = [None, None], []
    start = threading.Barrier(2)

    def work(k):
        try:
            start.wait()
            # several runs each, so that the two threads' steps really interleave
            results[k] = [_bits(masters[k].run(stop, RUN[1])) for _ in range(3)]
        except BaseException as exc:  # reported to the test, which fails with it
            errors.append(f"thread {k}: {type(exc).__name__}: {exc}")

    threads = [threading.Thread(target=work, args=(k,)) for k in (0, 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for m in masters:
        m.close()
    for _, folders in systems:
        for folder in folders.values():
            shutil.rmtree(folder, ignore_errors=True)
    print(json.dumps({"errors": errors, "differ": serial[0] != serial[1],
                      "same": [r is not None and all(x == serial[k] for x in r) for k, r in enumerate(results)]}))


def _task_cache(fmu_dir: str):
    """run_sample from two threads, then again from the first: the masters the cache holds."""
    from cosim.experiments import tasks

    sample = tasks.Sample(id=0, kind="robustness", controller="composite", values={}, plant={})
    counts, rows = [], []

    def run():
        rows.append(tasks.run_sample(sample, fmu_dir, stop_time=0.1, step=RUN[1]))
        counts.append(tasks.cache_info()["masters"])

    run()                                   # this thread: one master
    other = threading.Thread(target=run)    # another thread: a master of its own
    other.start()
    other.join()
    run()                                   # this thread again: its own master, reused
    keys = [key for key in tasks._MASTERS]
    threads = sorted({key[-1] for key in keys})
    released = tasks.release_cache()
    print(json.dumps({"counts": counts, "threads": len(threads), "released": released,
                      # compared as JSON: NaN (the settled metrics of a 0.1 s run) equals itself there
                      "rows_equal": len({json.dumps(r, sort_keys=True) for r in rows}) == 1,
                      "status": [r["status"] for r in rows]}))


# ------------------------------------------------------------------ tests
@pytest.fixture(params=[2, 3], ids=["fmi2", "fmi3"])
def fmus(request, fmu_dir):
    """The folder of the FMI 2.0 or the FMI 3.0 FMUs, and the version."""
    return (fmu_dir if request.param == 2 else request.getfixturevalue("fmu3_dir")), request.param


def _growth_mb(got) -> float:
    return (got["after"] - got["before"]) / 2 ** 20


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_a_reused_master_runs_1000_times_in_constant_memory(fmus):
    folder, version = fmus
    got = in_child("_cycles", str(folder), CYCLES, WARMUP_RUNS, False)
    growth = _growth_mb(got)
    print(f"FMI {version}: a master reused for {CYCLES} runs (reset each time): RSS "
          f"{got['before'] / 2 ** 20:.1f} -> {got['after'] / 2 ** 20:.1f} MB ({growth:+.2f} MB; after each tenth "
          f"{got['tenths']} MB)")
    assert got["same"], "a run of the reused master differs from its first"
    assert got["path_after"] == got["path_before"]
    assert growth < MAX_GROWTH_MB


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_1000_masters_made_and_freed_in_constant_memory(fmus):
    folder, version = fmus
    got = in_child("_cycles", str(folder), CYCLES, WARMUP_MASTERS, True, timeout=3600)
    growth = _growth_mb(got)
    # pythonfmu's FMI 2.0 binary: its own bytes per instantiation (module docstring), two per cycle
    allowed = MAX_GROWTH_MB + (2 * CYCLES * PYTHONFMU2_PER_INSTANCE / 2 ** 20 if version == 2 else 0.0)
    print(f"FMI {version}: {CYCLES} masters made, run and freed: RSS {got['before'] / 2 ** 20:.1f} -> "
          f"{got['after'] / 2 ** 20:.1f} MB ({growth:+.2f} MB, {growth * 2 ** 20 / CYCLES / 1e3:.2f} kB per "
          f"cycle; allowed {allowed:.1f} MB)")
    assert got["same"], "a fresh master's run differs from the first"
    assert got["path_after"] == got["path_before"], "sys.path grew with the instances made"
    assert growth < allowed


#: Measured before the extractions were shared (cosim.engine.fmufile): a master made from the .fmu
#: files kept about 97 kB (pythonfmu's core library, loaded anew from each new folder), 18.7 MB over
#: 200 masters on FMI 2.0; since, 0.7 MB (3.6 kB per master: pythonfmu's own, above).
FILE_MASTERS = 200


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_masters_made_from_fmu_files_share_the_extraction(fmus):
    folder, version = fmus
    got = in_child("_masters_from_files", str(folder), FILE_MASTERS, 10)
    growth = _growth_mb(got)
    allowed = MAX_GROWTH_MB + (2 * FILE_MASTERS * PYTHONFMU2_PER_INSTANCE / 2 ** 20 if version == 2 else 0.0)
    print(f"FMI {version}: {FILE_MASTERS} masters made from the .fmu files: RSS {growth:+.2f} MB "
          f"({growth * 2 ** 20 / FILE_MASTERS / 1e3:.2f} kB per master; allowed {allowed:.1f} MB)")
    assert got["same"], "a master's run differs from the first"
    assert got["left"] == [], "the closed masters left their extractions"
    assert growth < allowed


def test_instances_leave_sys_path_as_they_found_it(fmus):
    """pythonfmu added an instance's resources folder to sys.path and never took it out."""
    folder, _ = fmus
    got = in_child("_cycles", str(folder), 3, 1, True)
    assert got["path_after"] == got["path_before"] and got["same"]


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_50_instances_at_once_freed_in_random_order(fmus):
    folder, version = fmus
    seed = random.SystemRandom().randrange(2 ** 32)
    print(f"FMI {version}: {INSTANCES} instances freed in the order drawn with seed {seed}")
    got = in_child("_many_instances", str(folder), INSTANCES // 2, seed)
    assert got["differ"], "the payloads do not change the loops: the test would prove nothing"
    assert got["equal"] == [True, True], "a loop among 25 differs from the same loop alone"
    assert got["freed"] and got["again_ok"] and got["again_same"]
    assert got["path_after"] == got["path_before"]


def test_two_threads_give_the_serial_rows(fmus):
    folder, _ = fmus
    got = in_child("_threads", str(folder), 300)
    assert got["errors"] == []
    assert got["differ"]
    assert got["same"] == [True, True]


def test_task_cache_keeps_a_master_per_thread(fmu_dir):
    got = in_child("_task_cache", str(fmu_dir))
    assert got["status"] == ["ok", "ok", "ok"] and got["rows_equal"]
    # first thread: 1 master; the second thread adds its own; the first thread again reuses its own
    assert got["counts"] == [1, 2, 2]
    assert got["threads"] == 2 and got["released"] == 2


def test_rss_is_read_from_the_kernel():
    # the figure the tests above compare: the process's resident set, which a big array moves
    import numpy as np

    # 64 MiB, written: far more than the allocator's free pages can hold, so the kernel must add them
    before = _rss()
    block = np.ones(64 * 2 ** 20 // 8)
    assert _rss() - before > 32 * 2 ** 20
    del block
