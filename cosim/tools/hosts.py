"""The FMI hosts ``flexcosim check`` runs each FMU in, and what it finds of them.

An FMU that passes fmpy can still fail in the tools users drop it into: a
C++ engine that loads it into a process without Python, a C host that frees
it in another order. So ``check`` runs every FMU, with its inputs at their
start values, in each host it finds here and compares each host's outputs
with fmpy's, row by row:

``fmpy``
    the reference run itself (always there: a dependency).
``ecos``
    the Ecos C++ engine's command-line program, from the ``ecospy`` wheel
    (``pip install ecospy``; needs Intel TBB, ``apt-get install libtbb12``).
    It prints six decimals, so it agrees to 5e-7.
``libcosim``
    OSP libcosim through ``libcosimpy``, in a child process. Its observer
    holds values only after a step, so rows 1..N are compared. Its clock
    counts integer nanoseconds, so the step start times it passes differ from
    ``start + k h`` in the last bit (``9e6 / 1e9`` against ``9 * 0.001``):
    it agrees to :data:`LIBCOSIM_RTOL`.
``c``
    :file:`cosim/fmi/native/fmi2_runner.c`, compiled here with the system C
    compiler (``cc``): a C program without Python, libc and libdl only;
    bit-exact (17 significant digits).

A host that is missing is reported as not found, with what installs it, and
is never a problem of the FMU.
"""
from __future__ import annotations

import importlib.util
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Sequence

#: The hosts, in table order.
HOSTS = ("fmpy", "ecos", "libcosim", "c")
#: Relative agreement asked of libcosim (measured: a few units in the last place after 100 steps).
LIBCOSIM_RTOL = 1e-12
RUNNER_SOURCE = Path(__file__).resolve().parents[1] / "fmi" / "native" / "fmi2_runner.c"


@dataclass(frozen=True)
class Host:
    """One FMI host as found on this machine.

    Attributes
    ----------
    name : str
        One of :data:`HOSTS`.
    found : bool
    detail : str
        Its version or program when found; what installs it when not.
    """

    name: str
    found: bool
    detail: str


def _version(package: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(package)
    except PackageNotFoundError:
        return "?"


def _c_compiler() -> Optional[str]:
    return os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")


def find_hosts() -> Dict[str, Host]:
    """Which hosts this machine has.

    Returns
    -------
    dict of str to Host
        Keyed by :data:`HOSTS`, in that order.
    """
    hosts = {"fmpy": Host("fmpy", True, f"fmpy {_version('fmpy')}")}
    from ..engine.ecos import EcosUnavailableError, check_tbb, find_ecos_executable

    try:
        find_ecos_executable()
        check_tbb()
        hosts["ecos"] = Host("ecos", True, f"ecos of ecospy {_version('ecospy')}")
    except EcosUnavailableError as exc:  # the package, its program or TBB: the message says what to install
        hosts["ecos"] = Host("ecos", False, str(exc))
    if importlib.util.find_spec("libcosimpy") is not None:
        hosts["libcosim"] = Host("libcosim", True, f"libcosimpy {_version('libcosimpy')}")
    else:
        hosts["libcosim"] = Host("libcosim", False, "pip install libcosimpy")
    cc = _c_compiler()
    hosts["c"] = (Host("c", True, f"fmi2_runner, compiled with {cc}") if cc is not None and sys.platform.startswith("linux")
                  else Host("c", False, "needs Linux and a C compiler (apt-get install gcc)"))
    return hosts


def format_hosts(hosts: Dict[str, Host]) -> str:
    """One line: which hosts were found, and what installs the others."""
    found = ", ".join(f"{h.name} ({h.detail})" for h in hosts.values() if h.found)
    missing = "; ".join(f"{h.name}: {h.detail}" for h in hosts.values() if not h.found)
    return f"hosts found: {found or 'none'}" + (f"; not found: {missing}" if missing else "")


def compile_runner(out_dir: Path) -> Path:
    """Compile :data:`RUNNER_SOURCE` into ``out_dir``; return the program."""
    import fmpy  # its copy of the FMI 2.0 headers

    cc = _c_compiler()
    if cc is None:
        raise RuntimeError("no C compiler found (install gcc, e.g. `apt-get install gcc`, or set CC)")
    out = Path(out_dir) / "fmi2_runner"
    headers = Path(fmpy.__file__).parent / "c-code"
    done = subprocess.run([cc, "-O1", "-Wall", f"-I{headers}", str(RUNNER_SOURCE), "-o", str(out), "-ldl"],
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"compiling {RUNNER_SOURCE.name} failed: {done.stderr.strip()}")
    return out


def bare_env() -> Dict[str, str]:
    """This environment minus what could lend an FMU a Python: a host that lends it nothing."""
    return {k: v for k, v in os.environ.items()
            if k not in ("LD_PRELOAD", "PYTHONHOME", "PYTHONPATH", "FLEXCOSIM_LIBPYTHON")}


def run_in_c_host(runner: Path, unzipdir: str, model_identifier: str, guid: str, start: float, step: float,
                  steps: int, vrs: Sequence[int], timeout: float) -> List[List[float]]:
    """Rows of the Real value references ``vrs`` after initialisation and each step, from the C runner.

    Raises
    ------
    RuntimeError
        The runner failed; the message has its exit status and last lines.
    subprocess.TimeoutExpired
    """
    run = subprocess.run([str(runner), unzipdir, model_identifier, guid, repr(start), repr(step), str(steps),
                          *map(str, vrs)], capture_output=True, text=True, env=bare_env(), timeout=timeout)
    if run.returncode != 0:
        tail = " | ".join(run.stderr.strip().splitlines()[-3:])
        status = f"signal {-run.returncode}" if run.returncode < 0 else f"exit status {run.returncode}"
        raise RuntimeError(f"the C host ended with {status}: {tail or 'no message'}")
    return [[float(x) for x in line.split("\t")] for line in run.stdout.splitlines()]


def run_in_libcosim(fmu: Path, step: float, steps: int, names: Sequence[str], timeout: float) -> List[List[float]]:
    """Rows of ``names`` after each step, from libcosim in a child process (a crash stays there).

    Raises
    ------
    RuntimeError
        libcosim failed or crashed; the message says how.
    subprocess.TimeoutExpired
    """
    with tempfile.TemporaryDirectory(prefix="flexcosim_libcosim_") as scratch:
        run = subprocess.run([sys.executable, "-m", "cosim.tools.hosts", "libcosim", str(fmu), repr(step), str(steps),
                              json.dumps(list(names))], capture_output=True, text=True, timeout=timeout,
                             env=dict(os.environ, TMPDIR=scratch))
    rows = [line for line in run.stdout.splitlines() if line.startswith(_TAG)]
    if run.returncode != 0 or not rows:
        tail = " | ".join(line for line in run.stderr.strip().splitlines()[-2:])
        status = f"signal {-run.returncode}" if run.returncode < 0 else f"exit status {run.returncode}"
        raise RuntimeError(f"libcosim ended with {status}: {tail or 'no message'}")
    return json.loads(rows[-1][len(_TAG):])


def compare(host: str, reference: Sequence[Sequence[float]], rows: Sequence[Sequence[float]],
            names: Sequence[str], first_row: int = 0, decimals: Optional[int] = None,
            rtol: float = 0.0) -> List[str]:
    """Problems where ``rows`` (from row ``first_row`` of the reference on) differ from fmpy's.

    Parameters
    ----------
    host : str
    reference : sequence of sequence of float
        fmpy's rows: after initialisation, then after each step.
    rows : sequence of sequence of float
        The host's rows, one column per name.
    names : sequence of str
    first_row : int
        The reference row the host's first row stands for.
    decimals : int, optional
        The decimals the host prints; None: all of them.
    rtol : float
        Relative tolerance on top (0: bit-exact).

    Returns
    -------
    list of str
        The first difference of each column that differs, and a row-count
        mismatch.
    """
    problems = []
    expected = len(reference) - first_row
    if len(rows) != expected:
        problems.append(f"{host} gave {len(rows)} rows, expected {expected}")
    for j, name in enumerate(names):
        for k, (want_row, got_row) in enumerate(zip(reference[first_row:], rows)):
            want, got = float(want_row[j]), float(got_row[j])
            tol = rtol * max(1.0, abs(want))
            if decimals is not None:
                tol += 0.5 * 10.0 ** -decimals + 1e-12 + 4e-16 * abs(want)
            if not (abs(got - want) <= tol or (math.isnan(want) and math.isnan(got))):
                problems.append(f"{name} at step {k + first_row}: {host} {got!r}, fmpy {want!r}")
                break
    return problems


_TAG = "@@rows "


def _child(argv: Sequence[str]) -> int:
    """``python -m cosim.tools.hosts libcosim FMU STEP STEPS NAMES_JSON``: print the rows as one tagged JSON line."""
    from ..engine.libcosim import run_libcosim_fmu

    kind, fmu, step, steps, names = argv
    if kind != "libcosim":
        print(f"unknown host {kind!r}", file=sys.stderr)
        return 2
    h, n = float(step), int(steps)
    wanted = json.loads(names)
    rows = run_libcosim_fmu(fmu, n * h, h, [f"instance.{name}" for name in wanted])
    print(_TAG + json.dumps([[float(row[f"instance.{name}"]) for name in wanted] for row in rows]), flush=True)
    sys.stdout.flush()
    # libcosim's in-process engine may crash the interpreter's shutdown (as ecospy's does); the rows are out
    os._exit(0)


if __name__ == "__main__":
    sys.exit(_child(sys.argv[1:]))
