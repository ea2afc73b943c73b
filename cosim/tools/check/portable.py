"""Whether an FMU is portable, and a run of it with every Python of this machine hidden.

A portable FMU (``flexcosim build --portable``, :mod:`cosim.fmi.portable`)
carries its own Python runtime. :func:`portability` says whether an FMU does
and, where this machine allows mount namespaces (``unshare -m``, as root),
runs it in the C runner inside one (:func:`sandboxed`) in which every Python
installation, site folder and libpython of the machine, the virtual
environment and the home folder are covered by empty file systems
(:func:`hidden_paths`). The rows must equal those of the same runner outside.
"""
from __future__ import annotations

import contextlib
import glob
import os
import platform
import shutil
import site
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

from ...fmi.portable import portable_runtime, runner_arguments
from ..hosts.c_host import compile_runner
from ..hosts.common import bare_env

#: Where Python installations live on Linux machines besides this process's own prefixes.
PYTHON_GLOBS = ("/usr/lib/python3*", "/usr/lib64/python3*", "/usr/local/lib/python3*", "/opt/python*",
                "/usr/local/lib64/python3*")
#: Python programs and libraries outside those folders.
FILE_GLOBS = ("/usr/bin/python*", "/usr/local/bin/python*", "/bin/python*",
              "/usr/lib/x86_64-linux-gnu/libpython*", "/lib/x86_64-linux-gnu/libpython*", "/usr/lib64/libpython*",
              "/usr/local/lib/libpython*", "/usr/lib/libpython*")


def hidden_paths() -> Tuple[List[str], List[str]]:
    """The folders and files a sandbox covers: ``(folders, files)``, real paths, none inside another folder.

    Folders: the prefixes of this Python and of its base installation (a
    pyenv root included), its site folders, the virtual environment, the
    home folder and :data:`PYTHON_GLOBS`; files: :data:`FILE_GLOBS` and
    every libpython the loader knows (``ldconfig -p``).
    """
    home = os.path.expanduser("~")
    candidates = {sys.prefix, sys.base_prefix, sys.exec_prefix, sys.base_exec_prefix, home,
                  os.environ.get("PYENV_ROOT", os.path.join(home, ".pyenv")),
                  sysconfig.get_paths()["stdlib"], site.getusersitepackages(), *site.getsitepackages()}
    for pattern in PYTHON_GLOBS:
        candidates.update(glob.glob(pattern))
    folders: List[str] = []
    for path in sorted({os.path.realpath(p) for p in candidates if p and os.path.isdir(p)}):
        if path != "/" and not any(path == f or path.startswith(f + "/") for f in folders):
            folders.append(path)
    names = set()
    for pattern in FILE_GLOBS:
        names.update(glob.glob(pattern))
    done = subprocess.run(["ldconfig", "-p"], capture_output=True, text=True) if shutil.which("ldconfig") else None
    for line in (done.stdout.splitlines() if done is not None else ()):
        if "libpython" in line and "=>" in line:
            names.add(line.split("=>")[-1].strip())
    # covering the file itself covers every symbolic link to it
    files = sorted({os.path.realpath(p) for p in names if os.path.isfile(p)})
    files = [f for f in files if not any(f.startswith(d + "/") for d in folders)]
    return folders, files


_SCRIPT = ('set -e; for d in $HIDE_DIRS; do mount -t tmpfs -o size=64k,mode=0755 hidden "$d"; done; '
           'for f in $HIDE_FILES; do mount --bind /dev/null "$f"; done; exec "$@"')


def sandboxed(argv: Sequence[str]) -> Tuple[List[str], dict]:
    """The command and environment that run ``argv`` with every Python of this machine hidden.

    A private mount namespace (``unshare -m``) in which the folders and files
    of :func:`hidden_paths` are covered; the environment is
    :func:`~cosim.tools.hosts.common.bare_env` without any ``PYTHON*``
    variable. The paths must contain no blank.
    """
    folders, files = hidden_paths()
    env = {k: v for k, v in bare_env().items() if not k.startswith("PYTHON") and not k.startswith("VIRTUAL_ENV")}
    env.update(HIDE_DIRS=" ".join(folders), HIDE_FILES=" ".join(files), HOME="/nonexistent")
    return ["unshare", "-m", "--propagation", "private", "sh", "-c", _SCRIPT, "sandbox", *map(str, argv)], env


def sandbox_unavailable() -> Optional[str]:
    """Why no sandbox can be made here (None: mount namespaces work)."""
    if not sys.platform.startswith("linux") or shutil.which("unshare") is None:
        return "needs Linux with unshare (util-linux)"
    done = subprocess.run(["unshare", "-m", "--propagation", "private", "sh", "-c",
                           "mount -t tmpfs -o size=64k hidden /mnt"], capture_output=True, text=True)
    if done.returncode != 0:
        return f"mount namespaces are not allowed here ({done.stderr.strip() or 'unshare failed'}; run as root)"
    return None


@contextlib.contextmanager
def numpy_path_for(fmu: Path):
    """While checking ``fmu``: if it is portable, every host runs the models' numpy path (``FLEXCOSIM_NUMBA=0``).

    The interpreter a portable FMU carries has no numba, so in a host without
    Python it computes with numpy; fmpy, the reference of the checks, and the
    other hosts take the same path then, and each host is compared with the
    computation the FMU makes on its own (numba's differs in the last bits).
    """
    if portable_runtime(Path(fmu)) is None:
        yield
        return
    saved = os.environ.get("FLEXCOSIM_NUMBA")
    os.environ["FLEXCOSIM_NUMBA"] = "0"
    try:
        yield
    finally:
        if saved is None:
            os.environ.pop("FLEXCOSIM_NUMBA", None)
        else:
            os.environ["FLEXCOSIM_NUMBA"] = saved


def glibc_here() -> str:
    """This machine's glibc version ("2.36"), "" if not glibc."""
    name, version = platform.libc_ver()
    return version if name == "glibc" else ""


def _key(version: str) -> Tuple[int, ...]:
    return tuple(int(x) for x in version.split(".") if x.isdigit())


def _python_fmu(fmu: Path, fmi: int) -> bool:
    """Whether ``fmu`` is a Python FMU with the project's front binary (the packager's binary behind it)."""
    from ...fmi.export import CORE_SUFFIX

    suffix = f"{CORE_SUFFIX[fmi]}.so"
    try:
        with zipfile.ZipFile(fmu) as z:
            return any(n.startswith("binaries/") and n.endswith(suffix) for n in z.namelist())
    except (OSError, zipfile.BadZipFile):
        return False


def portability(fmu: Path, fmi: int, timeout: float = 600.0, run: bool = True) -> Tuple[List[str], List[str]]:
    """What :command:`flexcosim check` says about ``fmu``'s portability: ``(lines, problems)``.

    An ordinary FMU gets one line. A portable one gets the runtime it carries
    and its glibc floor against this machine's and, with ``run``, a run in
    the C runner inside the sandbox of :func:`sandboxed` (where the machine
    allows it) whose rows must equal the runner's outside.
    """
    name = Path(fmu).name
    manifest = portable_runtime(Path(fmu))
    if manifest is None:
        if not _python_fmu(Path(fmu), fmi):
            return [], []  # its binary needs no Python: portability is not ours to say
        return [f"portable: {name}: no (it runs in the host's Python or the one that built it)"], []
    lines = [f"portable: {name}: yes: Python {manifest['python']}, numpy {manifest['numpy']['numpy']}, "
             f"{len(manifest['stdlib_modules'])} standard-library modules, "
             f"{len(manifest['extension_modules'])} extension modules; needs Linux x86_64 with glibc "
             f">= {manifest['glibc']}"
             + (f" and libstdc++ >= {manifest['glibcxx']}" if manifest.get("glibcxx") else "")]
    problems: List[str] = []
    here = glibc_here()
    if here and _key(here) < _key(manifest["glibc"]):
        problems.append(f"it needs glibc {manifest['glibc']}, this machine has {here}")
        return lines, problems
    if not run:
        return lines, problems
    reason = sandbox_unavailable()
    if reason is not None:
        lines.append(f"portable: {name}: the run with every Python hidden was skipped: {reason}")
        return lines, problems
    with tempfile.TemporaryDirectory(prefix="flexcosim_portable_check_") as tmp:
        folder = Path(tmp) / "fmu"
        with zipfile.ZipFile(fmu) as z:
            z.extractall(folder)
        runner = compile_runner(Path(tmp), fmi)
        argv = [str(runner), *runner_arguments(folder, fmi, steps=10)]
        try:
            outside = subprocess.run(argv, capture_output=True, text=True, env=bare_env(), timeout=timeout)
            command, env = sandboxed(argv)
            inside = subprocess.run(command, capture_output=True, text=True, env=env, timeout=timeout, cwd="/")
        except subprocess.TimeoutExpired:
            return lines, problems + [f"the C runner did not finish within {timeout:g} s"]
    if inside.returncode != 0:
        tail = " | ".join(inside.stderr.strip().splitlines()[-3:])
        problems.append(f"with every Python of this machine hidden, the C runner failed "
                        f"(exit {inside.returncode}): {tail}")
    elif outside.returncode != 0 or inside.stdout != outside.stdout:
        problems.append("with every Python of this machine hidden, the C runner's rows differ from its rows outside")
    else:
        lines.append(f"portable: {name}: runs in the C runner with every Python of this machine hidden "
                     f"(10 steps, the rows equal those outside)")
    return lines, problems


__all__ = ["portability", "numpy_path_for", "sandboxed", "hidden_paths", "sandbox_unavailable", "glibc_here"]
