"""A copy of our plant FMU with faults injected for the tests of faults in a study.

:func:`poisoned_fmus` copies a folder of built FMUs and replaces the plant
FMU's entry script by one that wraps the model's ``do_step``: the faults are
read from the environment variable :data:`FAULTS_VARIABLE` of the process
running the FMU, a JSON object mapping ``"NAME=VALUE"`` (a plant parameter and
its value, such as ``"K[1]=1000.0"``) to a fault, so that one sample of a sweep
misbehaves and the others run as with the real FMU:

``"error"``
    doStep raises at the first step, which the FMU's binary answers with fmi2Error;
``"segfault"``
    the process reads address 0 (SIGSEGV) at the first step;
``"hang"``
    doStep never returns (it sleeps);
``"mark"``
    the first step appends the process id to the file named by
    :data:`MARKER_VARIABLE`; if the file was empty it then sleeps (until the
    test kills the process), else it carries on: the re-run is the real run.

Without the variable the copy behaves exactly as the original.
"""
from __future__ import annotations

import shutil
import zipfile
from pathlib import Path

FAULTS_VARIABLE = "FLEXCOSIM_TEST_FAULTS"
MARKER_VARIABLE = "FLEXCOSIM_TEST_MARKER"
PLANT = "FlexibleJointRobot.fmu"

_WRAPPER = '''

# ---- injected by the tests (tests/poisonfmus.py): faults keyed by a parameter's value
if not getattr(FlexibleJointRobot, "poisoned", False):
    import json as _json
    import os as _os
    import time as _time

    class FlexibleJointRobot(FlexibleJointRobot):
        poisoned = True

        def do_step(self, current_time, step_size):
            if current_time == 0.0:
                for item, fault in _json.loads(_os.environ.get("{faults}", "{{}}")).items():
                    name, _, value = item.partition("=")
                    if self.value(name) == float(value):
                        _fault(fault)
            return super().do_step(current_time, step_size)

    def _fault(fault):
        if fault == "error":
            raise RuntimeError("injected fault")  # the FMU's binary answers fmi2Error
        if fault == "segfault":
            import ctypes
            ctypes.string_at(0)
        elif fault == "hang":
            while True:
                _time.sleep(1.0)
        elif fault == "mark":
            marker = _os.environ["{marker}"]
            with open(marker, "a+") as stream:
                stream.seek(0)
                first = stream.read() == ""
                stream.write(f"{{_os.getpid()}}\\n")
            if first:
                _time.sleep(600.0)
'''.format(faults=FAULTS_VARIABLE, marker=MARKER_VARIABLE)


def poisoned_fmus(source: Path, dest: Path, names=("CompositeNNController.fmu",)) -> Path:
    """``dest`` holding the FMUs ``names`` of ``source`` and the poisoned copy of its plant FMU."""
    dest.mkdir(parents=True, exist_ok=True)
    for name in names:
        shutil.copy2(source / name, dest / name)
    with zipfile.ZipFile(source / PLANT) as original, zipfile.ZipFile(dest / PLANT, "w", zipfile.ZIP_DEFLATED) as out:
        module = original.read("resources/slavemodule.txt").decode().strip()
        entry = f"resources/{module}.py"
        for item in original.infolist():
            data = original.read(item)
            if item.filename == entry:
                data = data + _WRAPPER.encode()
            out.writestr(item, data)
    return dest
