"""``flexcosim check``: FMI 2.0 and 3.0 Co-Simulation compliance checks for any FMU.

For each FMU, :func:`check_fmu` runs

``validate``
    fmpy's :func:`fmpy.validation.validate_fmu` (schema and consistency of
    the modelDescription).
``units``
    every Real variable has a unit (directly or through its declared type)
    and every unit used is defined in ``UnitDefinitions``.
``dependencies``, ``state``, ``serialize``, ``reset``, ``fmpy``
    the checks that load the FMU's binary, in a child process (an FMU that
    crashes its host is reported, not fatal here): see
    :mod:`cosim.tools.check.dynamic`.
``ecos``, ``libcosim``, ``c-host``
    the FMU runs in each FMI host of the registry (:mod:`cosim.tools.hosts`)
    found on this machine, its inputs at their start values, and each host's
    outputs agree with fmpy's run to the host's tolerance. A host that is not
    installed, or does not take the FMU's FMI version, is skipped, and
    :func:`check_fmus` says which were found.

FMI 3.0 FMUs get the same checks: arrays are checked as their elements.
Everything is inferred from the model description (:mod:`cosim.tools.check.info`),
so third-party FMUs are checked the same way; the FMU is driven through the
engine's instances (:mod:`cosim.tools.check.driver`).

Modules: ``outcome`` (check names, outcomes, problems), ``info`` (the model
description), ``driver`` (an instance by variable name), ``dynamic`` (the
child's checks), ``front`` (:func:`check_fmu`), ``report``
(:func:`check_report`, :func:`check_fmus` and the table).

A check that could not run (a timeout, the crash of the run it compares
with) is not a pass: :func:`check_report` counts it ("N not checked") and
``flexcosim check`` exits 1, as for a problem.
"""
from .driver import CheckedInstance, FmiCallError, point, run_rows, signal
from .dynamic import HOST_STEPS, PROBE_AMPLITUDES, REPLAY_STEPS, WARMUP_STEPS
from .front import check_fmu
from .info import Info, Var, read_info
from .outcome import CHECKS, DYNAMIC, FAILED, NOT_RUN, OK, OTHER_HOSTS, SKIPPED, UNUSABLE, Outcome, Problem
from .report import Summary, check_fmus, check_report, format_table

__all__ = ["CHECKS", "DYNAMIC", "OTHER_HOSTS", "OK", "SKIPPED", "FAILED", "NOT_RUN", "Problem", "Outcome",
           "Info", "Var", "read_info", "CheckedInstance", "FmiCallError", "point", "signal", "run_rows",
           "WARMUP_STEPS", "REPLAY_STEPS", "HOST_STEPS", "PROBE_AMPLITUDES", "check_fmu", "check_fmus",
           "check_report", "Summary", "UNUSABLE", "format_table"]
