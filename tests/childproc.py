"""Run a test body in a fresh interpreter, so that a crash fails one test instead of the session.

Used where a third-party library can take the process down: ecospy's
in-process engine crashes the interpreter at exit, and a native fault in an
FMU under test must be observed, not suffered.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def run_body(module_file: str, body: str, *args, cwd=None, timeout: float = 300) -> str:
    """Call ``body(*args)`` of the test module at ``module_file`` in a child; return its stdout.

    The call's arguments must be literals (their ``repr`` is evaluated in the
    child). A non-zero exit (failed assertion, crash) fails the calling test
    with the child's output.
    """
    here = Path(module_file).resolve()
    code = (f"import sys; sys.path.insert(0, {str(here.parent)!r}); "
            f"import {here.stem} as m; m.{body}(*{args!r})")
    proc = subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)
    assert proc.returncode == 0, f"{body} exited with {proc.returncode}:\n{proc.stdout}\n{proc.stderr[-4000:]}"
    return proc.stdout
