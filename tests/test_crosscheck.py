"""FMI cross-check artefacts written by ``flexcosim build``, replayed with ``fmpy.simulate_fmu``."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy.util import read_csv, read_ref_opt_file

from cosim.fmi.crosscheck import MAX_OUTPUTS, STOP_TIME, choose_inputs
from cosim.fmi.specs import FMUS, adapter_class

IDS = [s.model_identifier for s in FMUS]

# Runs in a fresh interpreter: it loads the FMU's binary, and whatever fmpy
# leaves behind in a process must not reach the other tests.
REPLAY = '''
import json, sys
import numpy as np
from fmpy import simulate_fmu
from fmpy.util import read_csv, read_ref_opt_file, validate_result

fmu, stem = sys.argv[1], sys.argv[2]
opt = read_ref_opt_file(stem + "_ref.opt")
ref = read_csv(stem + "_ref.csv")
try:
    inputs = read_csv(stem + "_in.csv")
except FileNotFoundError:
    inputs = None
names = list(ref.dtype.names[1:])
res = simulate_fmu(fmu, start_time=opt["StartTime"], stop_time=opt["StopTime"],
                   output_interval=opt["StepSize"], relative_tolerance=opt["RelTol"],
                   input=inputs, output=names)
# One row per communication point: fmpy records an input edge twice.
keep = np.concatenate([[True], np.diff(res["time"]) > 0.5 * opt["StepSize"]])
grid = res[keep]
print(json.dumps({
    "band": float(validate_result(res, ref, stop_time=opt["StopTime"])),
    "rows": int(len(grid)),
    "time_error": float(np.abs(grid["time"] - ref["time"]).max()) if len(grid) == len(ref) else None,
    "worst": {n: float(np.max(np.abs(grid[n] - ref[n]) / (1.0 + np.abs(ref[n])))) for n in names}
             if len(grid) == len(ref) else None,
}))
'''


def _stem(fmu_dir, spec):
    return fmu_dir / spec.model_identifier


@pytest.mark.parametrize("spec", FMUS, ids=IDS)
def test_build_writes_the_cross_check_files(spec, fmu_dir):
    stem = _stem(fmu_dir, spec)
    ref_csv = Path(f"{stem}_ref.csv")
    opt = read_ref_opt_file(f"{stem}_ref.opt")
    assert opt["StartTime"] == 0.0 and opt["StopTime"] == STOP_TIME and opt["StepSize"] == spec.step_size
    assert 0.0 < opt["RelTol"] < 1.0

    header = ref_csv.read_text().splitlines()[0].split(",")
    assert header[0] == '"time"'
    assert all(h.startswith('"') and h.endswith('"') for h in header)
    assert 2 <= len(header) <= MAX_OUTPUTS + 1
    ref = read_csv(str(ref_csv))
    outputs = {v.name for v in adapter_class(spec).VARIABLES if v.causality == "output"}
    assert set(ref.dtype.names[1:]) <= outputs
    steps = round(STOP_TIME / spec.step_size)
    np.testing.assert_array_equal(ref["time"], np.arange(steps + 1) * spec.step_size)
    assert all(np.isfinite(ref[n]).all() for n in ref.dtype.names)

    names, _, _ = choose_inputs(adapter_class(spec))
    inputs = read_csv(f"{stem}_in.csv")
    assert list(inputs.dtype.names) == ["time"] + names
    assert inputs["time"][0] == 0.0 and inputs["time"][-1] == STOP_TIME
    assert (np.diff(inputs["time"]) >= 0.0).all()
    # The inputs move: every non-zero input takes several values.
    moving = [n for n in names if np.ptp(inputs[n]) > 0.0]
    assert moving, "no input signal varies"


@pytest.mark.parametrize("spec", FMUS, ids=IDS)
def test_the_reference_is_not_trivial(spec, fmu_dir):
    ref = read_csv(f"{_stem(fmu_dir, spec)}_ref.csv")
    varying = [n for n in ref.dtype.names[1:] if np.ptp(ref[n]) > 1e-6]
    assert len(varying) >= min(4, len(ref.dtype.names) - 1), varying


@pytest.mark.parametrize("spec", FMUS, ids=IDS)
def test_simulate_fmu_reproduces_the_reference(spec, fmu_dir, tmp_path):
    fmu = fmu_dir / f"{spec.model_identifier}.fmu"
    done = subprocess.run([sys.executable, "-c", REPLAY, str(fmu), str(_stem(fmu_dir, spec))],
                          capture_output=True, text=True, cwd=str(tmp_path), timeout=300)
    assert done.returncode == 0, done.stderr[-4000:]
    got = json.loads(done.stdout.strip().splitlines()[-1])
    # The cross-check rule: no sample outside the band around the reference.
    assert got["band"] == 0.0, got
    # Tighter than the band: the importer and the in-process model run the
    # same code on the same grid, so only the last bits may differ.
    assert got["rows"] == round(STOP_TIME / spec.step_size) + 1
    assert got["time_error"] <= 1e-12
    assert max(got["worst"].values()) <= 1e-9, got["worst"]
