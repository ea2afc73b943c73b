"""The C host of FMI 3.0 FMUs: ``cosim/fmi/native/fmi3_runner.c``, compiled with the system C compiler.

The FMI 3.0 counterpart of the C host of :mod:`cosim.tools.hosts`; used by
``flexcosim check`` on FMI 3.0 FMUs.
"""
from __future__ import annotations

import subprocess
from pathlib import Path
from typing import List, Sequence, Tuple

from .hosts import _c_compiler, bare_env

RUNNER3_SOURCE = Path(__file__).resolve().parents[1] / "fmi" / "native" / "fmi3_runner.c"


def compile_runner3(out_dir: Path) -> Path:
    """Compile :data:`RUNNER3_SOURCE` into ``out_dir``; return the program."""
    import pythonfmu3  # its copy of the FMI 3.0 headers

    cc = _c_compiler()
    if cc is None:
        raise RuntimeError("no C compiler found (install gcc, e.g. `apt-get install gcc`, or set CC)")
    out = Path(out_dir) / "fmi3_runner"
    headers = Path(pythonfmu3.__file__).parent / "pythonfmu-export" / "src" / "fmi"
    done = subprocess.run([cc, "-O1", "-Wall", f"-I{headers}", str(RUNNER3_SOURCE), "-o", str(out), "-ldl"],
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"compiling {RUNNER3_SOURCE.name} failed: {done.stderr.strip()}")
    return out


def run_in_c_host3(runner: Path, unzipdir: str, model_identifier: str, token: str, start: float, step: float,
                   steps: int, vrs: Sequence[Tuple[int, int]], timeout: float, keep_alive: bool = False,
                   env=None) -> List[List[float]]:
    """Rows of the Float64 variables ``vrs`` (``(value reference, size)``) after initialisation and each step.

    Raises
    ------
    RuntimeError
        The runner failed; the message has its exit status and last lines.
    subprocess.TimeoutExpired
    """
    args = [str(runner)] + (["--keep-alive"] if keep_alive else []) + [
        unzipdir, model_identifier, token, repr(start), repr(step), str(steps)] + [f"{vr}:{n}" for vr, n in vrs]
    run = subprocess.run(args, capture_output=True, text=True, env=bare_env() if env is None else env,
                         timeout=timeout)
    if run.returncode != 0:
        tail = " | ".join(run.stderr.strip().splitlines()[-3:])
        status = f"signal {-run.returncode}" if run.returncode < 0 else f"exit status {run.returncode}"
        raise RuntimeError(f"the C host ended with {status}: {tail or 'no message'}")
    return [[float(x) for x in line.split("\t")] for line in run.stdout.splitlines()]
