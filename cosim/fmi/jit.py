"""Optional numba kernels of the models: the one switch and the one cache.

A model keeps its plain-Python (numpy) path as the reference and may offer
compiled kernels for its hot loop. Whether they are used is decided here,
once per process:

* numba must import (it is the optional extra ``fast``);
* the environment variable ``FLEXCOSIM_NUMBA`` must not say no (``0``,
  ``false``, ``no`` or ``off``): ``FLEXCOSIM_NUMBA=0`` forces the plain path.

Compiled code is cached on disk so that an FMU's next instantiation, in this
process or another, does not compile again. numba keys its cache on the path
of the source file, and an FMU's files are unpacked into a new temporary
folder by every host and run, so :func:`load_kernels` imports a kernel module
from a copy of its source in a per-user folder (``~/.cache/flexcosim/numba``,
or ``$XDG_CACHE_HOME/flexcosim/numba``), named by a hash of the source: the
same source always has the same path, and so the same cache. The loaded
module is kept in ``sys.modules`` under that name, so two FMUs bundling the
same kernels share their compiled functions.

A kernel module is plain Python that imports neither numba nor the project
(inside an FMU, the project's modules are not importable under their own
names once the FMU's module has loaded): :func:`load_kernels` compiles every
function the module defines, in the copy it imports, with
``numba.njit(cache=True)``. Imported as part of its package, numba or not,
the same functions stay plain Python, which a model's plain path may call.

Standard library only (numba is imported only when wanted), like the rest of
an FMU's FMI path.
"""
from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
from pathlib import Path
from types import FunctionType, ModuleType
from typing import Optional

#: The environment variable that switches the compiled kernels off (``0``).
ENV = "FLEXCOSIM_NUMBA"
_OFF = ("0", "false", "no", "off")
_available: Optional[bool] = None


def numba_wanted() -> bool:
    """Whether ``FLEXCOSIM_NUMBA`` allows compiled kernels (unset: yes)."""
    return os.environ.get(ENV, "1").strip().lower() not in _OFF


def numba_available() -> bool:
    """Whether numba imports in this process (tried once)."""
    global _available
    if _available is None:
        try:
            import numba  # noqa: F401
        except Exception:  # a broken install is as good as none: the plain path runs
            _available = False
        else:
            _available = True
    return _available


def use_numba() -> bool:
    """Whether models should use their compiled kernels now (see the module docstring)."""
    return numba_wanted() and numba_available()


def _compile(module: ModuleType) -> None:
    """Replace every function ``module`` defines by numba's lazily compiled, cached dispatcher.

    Before any is called: a kernel calling another finds the dispatcher among
    the module's globals when numba compiles it, as a decorated one would.
    """
    import numba

    for name, value in list(vars(module).items()):
        if isinstance(value, FunctionType) and value.__module__ == module.__name__:
            setattr(module, name, numba.njit(cache=True)(value))


def cache_dir() -> Path:
    """The per-user folder of the kernels' source copies and numba's cache."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "flexcosim" / "numba"


def load_kernels(source: str, text: Optional[bytes] = None) -> Optional[ModuleType]:
    """Import the kernel module ``source`` (a file path) through its cached copy.

    Parameters
    ----------
    source : str
        Path of a kernel module (module docstring): plain functions that
        numba can compile.
    text : bytes, optional
        Its source, if already read: a host may delete an FMU's unpacked
        files while the process goes on, so a caller keeps the text of
        its first read for the next instances.

    Returns
    -------
    module or None
        The module, or None when the kernels are not wanted, numba is
        missing, or the module fails to load (the caller then takes its
        plain path).
    """
    if not use_numba():
        return None
    if text is None:
        try:
            text = Path(source).read_bytes()
        except OSError:
            return None
    digest = hashlib.sha256(text).hexdigest()[:16]
    name = f"flexcosim_kernels_{Path(source).stem.lstrip('_')}_{digest}"
    module = sys.modules.get(name)
    if module is not None:
        return module
    folder = cache_dir()
    target = folder / f"{name}.py"
    try:
        if not target.is_file() or target.read_bytes() != text:
            folder.mkdir(parents=True, exist_ok=True)
            # written aside and renamed: a concurrent process never imports half a file
            partial = folder / f".{name}.{os.getpid()}.tmp"
            partial.write_bytes(text)
            os.replace(partial, target)
        spec = importlib.util.spec_from_file_location(name, target)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        _compile(module)
    except Exception:  # no writable home, a numba that cannot compile: the plain path
        return None
    sys.modules[name] = module
    return module
