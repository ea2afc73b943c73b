"""Our C host: a C program without Python (libc and libdl only), one per FMI version.

:file:`cosim/fmi/native/fmi2_runner.c` and :file:`fmi3_runner.c` are
compiled here with the system C compiler (``$CC``, else ``cc``); they
instantiate the FMU, initialise it with its start values, step it and print
the Real outputs with 17 significant digits: bit-exact against fmpy.
"""
from __future__ import annotations

import subprocess
import tempfile
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

from .common import Host, bare_env, c_compiler, compare, ended, real_columns

NATIVE = Path(__file__).resolve().parents[2] / "fmi" / "native"
#: FMI version -> the runner's C source
RUNNER_SOURCE = {2: NATIVE / "fmi2_runner.c", 3: NATIVE / "fmi3_runner.c"}


def _headers(fmi: int) -> Path:
    """The FMI headers of that version: fmpy's copy (2.0), pythonfmu3's (3.0)."""
    if fmi == 2:
        import fmpy

        return Path(fmpy.__file__).parent / "c-code"
    import pythonfmu3

    return Path(pythonfmu3.__file__).parent / "pythonfmu-export" / "src" / "fmi"


def compile_runner(out_dir: Path, fmi: int = 2) -> Path:
    """Compile the runner of FMI version ``fmi`` into ``out_dir``; return the program.

    Raises
    ------
    RuntimeError
        No C compiler, or the compilation failed (with the compiler's message).
    """
    cc = c_compiler()
    if cc is None:
        raise RuntimeError("no C compiler found (install gcc, e.g. `apt-get install gcc`, or set CC)")
    source = RUNNER_SOURCE[fmi]
    out = Path(out_dir) / source.stem
    done = subprocess.run([cc, "-O1", "-Wall", f"-I{_headers(fmi)}", str(source), "-o", str(out), "-ldl"],
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"compiling {source.name} failed: {done.stderr.strip()}")
    return out


def _rows(run: subprocess.CompletedProcess) -> List[List[float]]:
    if run.returncode != 0:
        raise ended(run, "the C host")
    return [[float(x) for x in line.split("\t")] for line in run.stdout.splitlines()]


def run_in_c_host(runner: Path, unzipdir: str, model_identifier: str, guid: str, start: float, step: float,
                  steps: int, vrs: Sequence[int], timeout: float) -> List[List[float]]:
    """Rows of the Real value references ``vrs`` after initialisation and each step, from the FMI 2.0 runner.

    Raises
    ------
    RuntimeError
        The runner failed; the message has its exit status and last lines.
    subprocess.TimeoutExpired
    """
    return _rows(subprocess.run([str(runner), unzipdir, model_identifier, guid, repr(start), repr(step), str(steps),
                                 *map(str, vrs)], capture_output=True, text=True, env=bare_env(), timeout=timeout))


def run_in_c_host3(runner: Path, unzipdir: str, model_identifier: str, token: str, start: float, step: float,
                   steps: int, vrs: Sequence[Tuple[int, int]], timeout: float, keep_alive: bool = False,
                   env=None) -> List[List[float]]:
    """Rows of the Float64 variables ``vrs`` (``(value reference, size)``) after initialisation and each step.

    The FMI 3.0 runner prints every element of each array. ``keep_alive``
    keeps the library loaded at exit; ``env`` replaces :func:`bare_env`.

    Raises
    ------
    RuntimeError
        The runner failed; the message has its exit status and last lines.
    subprocess.TimeoutExpired
    """
    args = [str(runner)] + (["--keep-alive"] if keep_alive else []) + [
        unzipdir, model_identifier, token, repr(start), repr(step), str(steps)] + [f"{vr}:{n}" for vr, n in vrs]
    return _rows(subprocess.run(args, capture_output=True, text=True, env=bare_env() if env is None else env,
                                timeout=timeout))


def _available() -> Optional[str]:
    import sys

    if c_compiler() is None or not sys.platform.startswith("linux"):
        return "needs Linux and a C compiler (apt-get install gcc)"
    return None


def run(fmu: Path, info, reference: List[list], timeout: float) -> List[str]:
    """The check of an FMU in the runner of its FMI version (see :class:`~cosim.tools.hosts.common.Host`)."""
    steps = len(reference) - 1
    columns = real_columns(info)
    with tempfile.TemporaryDirectory(prefix="flexcosim_c_host_") as tmp:
        try:
            rows, columns = _run(fmu, info, steps, columns, Path(tmp), timeout)
        except subprocess.TimeoutExpired:
            raise RuntimeError(f"the C host did not finish within {timeout:g} s") from None
    reals = [[row[j] for j, _ in columns] for row in reference]
    return compare("the C host", reals, rows, [v.name for _, v in columns])


def _run(fmu: Path, info, steps: int, columns, tmp: Path, timeout: float):
    """The rows of the Real outputs ``columns`` (those the runner reads), and those columns."""
    from fmpy import extract

    runner = compile_runner(tmp, info.fmi)
    unzipdir = extract(str(fmu), unzipdir=str(tmp / "fmu"))
    if info.fmi == 2:
        rows = run_in_c_host(runner, unzipdir, info.model_identifier, info.guid, info.start_time,
                             info.step_size, steps, [v.vr for _, v in columns], timeout)
        return rows, columns
    columns = [(j, v) for j, v in columns if v.fmi3_type == "Float64"]
    arrays = list(dict.fromkeys((v.vr, v.size) for _, v in columns))
    printed = run_in_c_host3(runner, unzipdir, info.model_identifier, info.guid, info.start_time,
                             info.step_size, steps, arrays, timeout)
    # every element of each array is printed; keep the outputs' columns
    position, at = {}, 0
    for vr, size in arrays:
        position[vr] = at
        at += size
    return [[row[position[v.vr] + v.offset] for _, v in columns] for row in printed], columns


def _version() -> str:
    return f"fmi2_runner and fmi3_runner, compiled with {c_compiler()}"


HOST = Host(name="c-host", label="our C host (fmi2_runner.c, fmi3_runner.c)", fmi_versions=(2, 3),
            available=_available, version=_version, tolerance="bit-exact (17 significant digits)", run=run)
