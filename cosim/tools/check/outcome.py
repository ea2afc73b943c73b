"""What a check finds: the check names, an :class:`Outcome` per check and FMU, a :class:`Problem` per finding."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import List

from ..hosts import CHECK_HOSTS, HOSTS

#: Checks that load the FMU's binary (run in a child process); "fmpy" is the run the hosts are compared with.
DYNAMIC = ("dependencies", "state", "serialize", "reset") + tuple(n for n in CHECK_HOSTS if HOSTS[n].reference)
#: The other hosts, run after the child (:mod:`cosim.tools.hosts`).
OTHER_HOSTS = tuple(n for n in CHECK_HOSTS if not HOSTS[n].reference)
#: The checks, in table order.
CHECKS = ("validate", "units") + DYNAMIC + OTHER_HOSTS

OK, SKIPPED, FAILED, NOT_RUN = "ok", "skipped", "FAIL", "not run"
#: The note of the checks of an FMU that cannot be opened or run here (one problem says why; the
#: report gives it no column of "not run"s)
UNUSABLE = "the FMU cannot be opened or run here"


@dataclass(frozen=True)
class Problem:
    """One finding of a check.

    Attributes
    ----------
    fmu : str
        File name of the FMU.
    check : str
        One of :data:`CHECKS`; empty for what keeps the FMU from being
        checked at all (not an FMU, no binary for this platform, ...).
    message : str
    """

    fmu: str
    check: str
    message: str

    def __str__(self) -> str:
        return f"{self.fmu}: {self.check + ': ' if self.check else ''}{self.message}"


@dataclass
class Outcome:
    """Result of one check on one FMU: ``status`` is ok, FAIL, skipped or not run."""

    status: str = NOT_RUN
    problems: List[str] = field(default_factory=list)
    note: str = ""
