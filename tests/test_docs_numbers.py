"""The numbers the docs print, printed again by the commands that made them.

* Every run of docs/results.md (``flexcosim report``'s table) whose status is a divergence
  diverges again at the time printed there, to the millisecond: ``flexcosim run`` of that
  scenario and controller over the same 40 s prints the same status.
* ``flexcosim demo`` prints the table the README shows, to the digit (``slow``: it builds the
  FMUs and co-simulates 2 x 40 s, about 40 s of wall time).
"""
from __future__ import annotations

import re
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results.md"
README = ROOT / "README.md"
#: A row of the report's table: scenario, controller, seven columns, status.
ROW = re.compile(r"^\| (\S+) \| (\S+) \|(?: [^|]+ \|){6} (diverged at t = [0-9.]+ s) \|$", re.M)


def flexcosim(*args, cwd, timeout=600):
    return subprocess.run([sys.executable, "-m", "cosim.tools.cli", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)


def documented_divergences():
    """``[(scenario, controller, "diverged at t = ... s")]`` of docs/results.md."""
    return ROW.findall(RESULTS.read_text(encoding="utf-8"))


def test_the_documented_divergences_are_found():
    found = documented_divergences()
    # stiff/aim, stiff/aim-true, soft/composite, soft/rigid, soft/pd when this was written
    assert len(found) >= 5, found
    assert ("soft", "rigid", "diverged at t = 3.594 s") in found


def test_documented_divergence_times_are_what_the_runs_give(fmu_dir, tmp_path):
    def run(row):
        scenario, controller, _ = row
        out = tmp_path / f"{scenario}-{controller}"
        return flexcosim("run", scenario, "--controller", controller, "--stop-time", 40, "--fmu-dir", fmu_dir,
                         "--no-progress", "--out", out, cwd=tmp_path)

    rows = documented_divergences()
    with ThreadPoolExecutor(2) as pool:   # two runs at a time: the two cores of CI
        done = list(pool.map(run, rows))
    wrong = []
    for (scenario, controller, status), proc in zip(rows, done):
        assert proc.returncode == 0, f"{scenario}/{controller}: exit {proc.returncode}\n{proc.stderr[-2000:]}"
        said = re.search(r"^status: (.*?)(?: \(|$)", proc.stdout, re.M)
        if said is None or said.group(1) != status:
            wrong.append(f"{scenario}/{controller}: docs say {status!r}, the run says "
                         f"{said.group(1) if said else proc.stdout[-300:]!r}")
    assert not wrong, "\n".join(wrong)


def _readme_demo_block() -> list:
    """The lines of the README's sample of ``flexcosim demo`` (its ```text block after the command)."""
    text = README.read_text(encoding="utf-8")
    start = text.index("flexcosim demo\n```")
    block = text[text.index("```text\n", start) + len("```text\n"):]
    return block[:block.index("```")].splitlines()


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_the_demo_prints_the_readmes_table(tmp_path):
    # the README's command as it stands: FMUs into build/fmus, results into results/demo/
    proc = flexcosim("demo", "--no-progress", cwd=tmp_path, timeout=1800)
    assert proc.returncode == 0, proc.stderr[-3000:]
    printed = proc.stdout.splitlines()
    documented = _readme_demo_block()
    # everything but the wall times: the metrics header, the table and the last line
    table = [line for line in documented if line.startswith(("|", "Metrics of", "results,"))]
    assert len(table) == 6, documented
    missing = [line for line in table if line not in printed]
    assert not missing, "the README shows lines the demo no longer prints:\n" + "\n".join(missing) + \
        "\n--- the demo printed:\n" + proc.stdout
    # the lines with wall times say the same things, with this machine's times: the build and the runs
    for line in documented:
        if line in table or not line:
            continue
        head = line.split(" co-simulated in ")[0] + " co-simulated in " if " co-simulated in " in line \
            else line.rsplit(" in ", 1)[0] + " in "
        assert any(p.startswith(head) for p in printed), line
