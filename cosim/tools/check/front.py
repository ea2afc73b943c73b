""":func:`check_fmu`: every check of one FMU, the dynamic ones in a child process, then the hosts."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Dict, List, Optional, Tuple

from ...engine.fmufile import why_not_an_fmu, why_not_runnable
from ...fmi.naming import platform_folder
from ..hosts import HOSTS, Skip
from ..hosts.common import has_binary
from .dynamic import CHILD_TAG
from .info import Info, read_info
from .outcome import CHECKS, DYNAMIC, FAILED, NOT_RUN, OK, OTHER_HOSTS, SKIPPED, UNUSABLE, Outcome, Problem


def _check_validate(path) -> Outcome:
    from fmpy.validation import validate_fmu

    why = why_not_an_fmu(path)
    if why is not None:
        return Outcome(FAILED, [f"not an FMU: {why}"])
    try:
        messages = validate_fmu(str(path))
    except Exception as exc:  # fmpy raises on FMUs it cannot open at all
        messages = [f"fmpy cannot validate the FMU: {exc}"]
    return Outcome(FAILED if messages else OK, [str(m).strip() for m in messages])


def _check_units(info: Info) -> Outcome:
    problems = []
    defined = set(info.units_defined)
    for name, unit in info.real_units.items():
        if not unit:
            problems.append(f"Real {name} has no unit")
        elif unit not in defined:
            problems.append(f"Real {name} has unit {unit!r}, which UnitDefinitions does not define")
    return Outcome(FAILED if problems else OK, problems)


def _run_child(path: Path, timeout: float) -> Tuple[Dict[str, dict], str]:
    """Run :func:`~cosim.tools.check.dynamic.child_main` in a new interpreter; its results by check and a crash note."""
    cmd = [sys.executable, "-m", "cosim.tools.check", "--child", str(path)]
    # The child's own clean-up cannot run when the FMU crashes it or it is
    # killed at the timeout: its temporary files (the unpacked FMU, whatever
    # the FMU writes) go to a folder that is removed here in any case.
    scratch = tempfile.mkdtemp(prefix="flexcosim_check_")
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                              env=dict(os.environ, TMPDIR=scratch))
    except subprocess.TimeoutExpired as exc:
        out, crash = exc.stdout or "", f"did not finish within {timeout:g} s"
        if isinstance(out, bytes):
            out = out.decode("utf-8", "replace")
    else:
        out = proc.stdout
        crash = "" if proc.returncode == 0 else (
            f"the host process died with {'signal ' + str(-proc.returncode) if proc.returncode < 0 else 'exit code ' + str(proc.returncode)}"
            + (f": {proc.stderr.strip().splitlines()[-1]}" if proc.stderr.strip() else ""))
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    results, running = {}, None
    for line in out.splitlines():
        if line.startswith(CHILD_TAG):
            item = json.loads(line[len(CHILD_TAG):])
            if "begin" in item:
                running = item["begin"]
            else:
                results[item["check"]] = item
                running = None
    if crash and running is not None:
        results[running] = {"check": running, "problems": [f"{crash} during this check"]}
    return results, crash


def _in_host(name: str, path: Path, info: Info, reference: List[list], timeout: float) -> Outcome:
    """The FMU in the host ``name`` of the registry, compared with fmpy's rows ``reference``."""
    host = HOSTS[name]
    if info.fmi not in host.fmi_versions:
        return Outcome(SKIPPED, note=f"an FMI {', '.join(f'{v}.0' for v in host.fmi_versions)} host here; "
                                     f"the FMU is FMI {info.fmi}.0")
    why = host.available()
    if why is not None:
        return Outcome(SKIPPED, note=f"not found: {why}")
    if not has_binary(path, info.fmi, info.model_identifier):
        return Outcome(SKIPPED, note=f"the FMU has no {platform_folder(info.fmi)} binary")
    try:
        problems = host.run(path, info, reference, timeout)
    except Skip as exc:
        return Outcome(SKIPPED, note=str(exc))
    except RuntimeError as exc:
        return Outcome(FAILED, [str(exc)])
    return Outcome(FAILED if problems else OK, problems)


def check_fmu(path, *, c_host: bool = True, timeout: float = 600.0,
              outcomes: Optional[Dict[str, Outcome]] = None) -> List[Problem]:
    """Run every check of :data:`~cosim.tools.check.outcome.CHECKS` on one FMU.

    Parameters
    ----------
    path : path-like
        The ``.fmu`` file (ours or a third party's).
    c_host : bool
        Run the FMU in the hosts other than fmpy (Ecos, libcosim, our C
        host; each skipped anyway when it is not installed).
    timeout : float
        Seconds allowed for the child process and for each host's run.
    outcomes : dict, optional
        Filled with one :class:`Outcome` per check (for the table).

    Returns
    -------
    list of Problem
        Empty when the FMU passes; skipped checks, and checks that could
        not run (``NOT_RUN`` in ``outcomes``), are not problems. An FMU
        that cannot be read, or lacks its binary or Python code, has one
        problem that says so and its other checks ``NOT_RUN`` with the note
        :data:`~cosim.tools.check.outcome.UNUSABLE`.
    """
    path = Path(path)
    outcomes = {} if outcomes is None else outcomes
    for name in CHECKS:
        outcomes[name] = Outcome()
    outcomes["validate"] = _check_validate(path)
    try:
        info = read_info(path)
    except ValueError as exc:
        # one problem, not one per check: validate already failed on the same file
        if outcomes["validate"].status != FAILED:
            outcomes["validate"] = Outcome(FAILED, [str(exc)])
        for name in ("units",) + DYNAMIC + OTHER_HOSTS:
            outcomes[name] = Outcome(NOT_RUN, note=UNUSABLE)
        return _problems(path, outcomes)
    outcomes["units"] = _check_units(info)
    if info.model_identifier is None:
        for name in DYNAMIC + OTHER_HOSTS:
            outcomes[name] = Outcome(SKIPPED, note="no Co-Simulation interface")
        return _problems(path, outcomes)
    why = why_not_runnable(path)
    if why is not None:
        # one problem instead of a crash note from every run that would load it
        for name in DYNAMIC + OTHER_HOSTS:
            outcomes[name] = Outcome(NOT_RUN, note=UNUSABLE)
        return _problems(path, outcomes) + [Problem(path.name, "", why)]

    results, crash = _run_child(path, timeout)
    reference = None
    for name in DYNAMIC:
        item = results.get(name)
        if item is None:
            outcomes[name] = Outcome(NOT_RUN, note=crash or "not run")
        elif "skipped" in item:
            outcomes[name] = Outcome(SKIPPED, note=item["skipped"])
        elif "reference" in item:
            reference = item["reference"]
            outcomes[name] = Outcome(OK)
        else:
            problems = item.get("problems", [])
            outcomes[name] = Outcome(FAILED if problems else OK, problems)
    for host in OTHER_HOSTS:
        if crash:
            outcomes[host] = Outcome(NOT_RUN, note=f"the fmpy run it is compared with failed: {crash}")
        elif not c_host:
            outcomes[host] = Outcome(SKIPPED, note="switched off")
        elif reference is None:
            outcomes[host] = Outcome(NOT_RUN, note="no fmpy run to compare with")
        else:
            outcomes[host] = _in_host(host, path, info, reference, timeout)
    return _problems(path, outcomes)


def _problems(path: Path, outcomes: Dict[str, Outcome]) -> List[Problem]:
    return [Problem(path.name, name, msg) for name in CHECKS for msg in outcomes[name].problems]
