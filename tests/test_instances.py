"""Several instances of the project's FMUs in one process, and instance churn.

* Two robots (a plant and a composite controller each, with different
  parameters) and the AIM controller, all in one process and stepped
  interleaved: each robot's trajectory, and the AIM controller's outputs,
  equal bit for bit what each gives alone in a process of its own.
* 200 instantiate/free cycles of each FMU in one process: the growth of the
  resident set size is printed and must stay under 10 MB.

Every body runs in a fresh interpreter (``in_child``), so one FMU's leftovers
cannot make another test pass or fail, and a crash fails the test only.
"""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from childproc import run_body
from cosim.fmi.specs import FMUS

STEPS = 300
CYCLES = 200
WARMUP_CYCLES = 10
MAX_RSS_GROWTH_MB = 10.0
MEASURED = [f"{v}[{i}]" for v in ("q", "dq", "qf", "dqf") for i in (1, 2)]
#: Robot B differs from robot A in its payload and start posture.
ROBOT_B = {"m[2]": 2.0, "q0[1]": 0.3, "qf0[1]": 0.3}
AIM = "AdaptiveManifoldController"


def in_child(body: str, *args, timeout=600):
    """Run ``body(*args)`` of this module in a new interpreter; return its last stdout line as JSON."""
    return json.loads(run_body(__file__, body, *args, timeout=timeout).strip().splitlines()[-1])


# ------------------------------------------------------------- child side
class Opened:
    """An FMU extracted once, from which instances are made (child side)."""

    def __init__(self, path: str):
        from fmpy import extract

        from cosim.tools.check import read_info

        self.info = read_info(path)
        self.unzipdir = extract(path)

    def instance(self, name, parameters=None):
        from cosim.tools.check import CheckedInstance

        inst = CheckedInstance(self.info, self.unzipdir, name)
        inst.init(parameters or {})
        return inst

    def outputs(self):
        return [v.name for v in self.info.outputs if v.type == "Real"]


class Robot:
    """A plant and a controller in a Gauss-Seidel loop: controller reads, then the plant."""

    def __init__(self, plant: Opened, ctrl: Opened, name: str, plant_parameters=None):
        self.plant = plant.instance(f"{name}_plant", plant_parameters)
        self.ctrl = ctrl.instance(f"{name}_ctrl")
        self.rows = []

    def exchange(self):
        y = self.plant.get(MEASURED)
        self.ctrl.set(dict(zip(MEASURED, y)))
        tau = self.ctrl.get(["tau[1]", "tau[2]"])
        self.plant.set({"tau[1]": tau[0], "tau[2]": tau[1]})
        self.rows.append(y + tau)
        return y

    def free(self):
        self.plant.free()
        self.ctrl.free()


class Shadow:
    """The AIM controller fed with measurements (open loop): records all its Real outputs."""

    def __init__(self, aim: Opened):
        self.inst = aim.instance("aim")
        self.names = aim.outputs()
        self.rows = []

    def exchange(self, measured):
        self.inst.set(dict(zip(MEASURED, measured)))
        self.rows.append(self.inst.get(self.names))

    def free(self):
        self.inst.free()


def _robot_alone(plant_path, ctrl_path, plant_parameters, out_file):
    plant, ctrl = Opened(plant_path), Opened(ctrl_path)
    robot = Robot(plant, ctrl, "alone", plant_parameters)
    for k in range(STEPS):
        robot.exchange()
        robot.plant.step(k)
        robot.ctrl.step(k)
    robot.free()
    Path(out_file).write_text(json.dumps(robot.rows))
    print(json.dumps({"rows": len(robot.rows)}))


def _aim_alone(aim_path, measured_file, out_file):
    shadow = Shadow(Opened(aim_path))
    for k, y in enumerate(json.loads(Path(measured_file).read_text())):
        shadow.exchange(y[:len(MEASURED)])
        shadow.inst.step(k)
    shadow.free()
    Path(out_file).write_text(json.dumps(shadow.rows))
    print(json.dumps({"rows": len(shadow.rows)}))


def _together(plant_path, ctrl_path, aim_path, out_file):
    plant, ctrl = Opened(plant_path), Opened(ctrl_path)
    a = Robot(plant, ctrl, "a")
    b = Robot(plant, ctrl, "b", ROBOT_B)
    shadow = Shadow(Opened(aim_path)) if aim_path else None
    for k in range(STEPS):
        ya = a.exchange()
        b.exchange()
        if shadow:
            shadow.exchange(ya)
        # Interleaved, so state shared between instances of any kind would show.
        b.plant.step(k)
        a.ctrl.step(k)
        if shadow:
            shadow.inst.step(k)
        a.plant.step(k)
        b.ctrl.step(k)
    for unit in (a, b, shadow):
        if unit:
            unit.free()
    Path(out_file).write_text(json.dumps({"a": a.rows, "b": b.rows, "aim": shadow.rows if shadow else None}))
    print(json.dumps({"rows": len(a.rows)}))


def _rss_cycles(path, cycles, warmup):
    import psutil

    opened = Opened(path)
    process = psutil.Process()

    def cycle(i):
        inst = opened.instance(f"cycle{i}")
        inst.step(0)
        inst.free()

    for i in range(warmup):
        cycle(i)
    before = process.memory_info().rss
    for i in range(cycles):
        cycle(warmup + i)
    after = process.memory_info().rss
    print(json.dumps({"before": before, "after": after}))


# ------------------------------------------------------------------ tests
def _fmu(fmu_dir, model_identifier):
    return fmu_dir / f"{model_identifier}.fmu"


def test_two_robots_and_aim_in_one_process_equal_their_single_runs(fmu_dir, tmp_path):
    plant, ctrl = _fmu(fmu_dir, "FlexibleJointRobot"), _fmu(fmu_dir, "CompositeNNController")
    aim = _fmu(fmu_dir, AIM)
    # the AIM FMU is one the project builds: missing, it is a broken build, not a reason to skip
    assert any(s.model_identifier == AIM for s in FMUS) and aim.exists(), f"{aim.name} was not built"
    in_child("_robot_alone", str(plant), str(ctrl), {}, str(tmp_path / "a.json"))
    in_child("_robot_alone", str(plant), str(ctrl), ROBOT_B, str(tmp_path / "b.json"))
    in_child("_together", str(plant), str(ctrl), str(aim), str(tmp_path / "all.json"))
    alone_a = json.loads((tmp_path / "a.json").read_text())
    alone_b = json.loads((tmp_path / "b.json").read_text())
    together = json.loads((tmp_path / "all.json").read_text())
    assert together["a"] == alone_a
    assert together["b"] == alone_b
    # The robots really differ, and really move.
    assert alone_a != alone_b
    assert max(abs(row[0]) for row in alone_a) > 1e-3
    in_child("_aim_alone", str(aim), str(tmp_path / "a.json"), str(tmp_path / "aim.json"))
    assert together["aim"] == json.loads((tmp_path / "aim.json").read_text())


@pytest.mark.parametrize("spec", FMUS, ids=[s.model_identifier for s in FMUS])
def test_instantiate_free_cycles_do_not_leak(spec, fmu_dir):
    fmu = _fmu(fmu_dir, spec.model_identifier)
    assert fmu.exists(), f"{fmu.name} was not built"
    got = in_child("_rss_cycles", str(fmu), CYCLES, WARMUP_CYCLES)
    growth = (got["after"] - got["before"]) / 2 ** 20
    print(f"{spec.model_identifier}: RSS {got['before'] / 2 ** 20:.1f} MB -> {got['after'] / 2 ** 20:.1f} MB "
          f"over {CYCLES} instantiate/free cycles (growth {growth:+.2f} MB)")
    assert growth < MAX_RSS_GROWTH_MB
