"""The FMI hosts of the project, in one registry: ``check`` runs FMUs in them, ``bench`` times them.

An FMU that passes fmpy can still fail in the tools users drop it into: a
C++ engine that loads it into a process without Python, a C host that frees
it in another order. So ``flexcosim check`` runs every FMU, with its inputs
at their start values, in each host it finds here and compares each host's
outputs with fmpy's, row by row; ``flexcosim bench`` times the hosts that
run SSP files as peers of our master.

Each host is one module with one :class:`~cosim.tools.hosts.common.Host`
record, ``HOST`` (name, FMI versions, ``available()``, ``run`` for check,
tolerance, ``time_ssp`` for bench); :data:`HOSTS` lists them in table
order. A new host is a new module and one line here. The table of
docs/guide/hosts.md is written from this registry (:func:`host_table`).

A host that is missing is reported as not found, with what installs it, and
is never a problem of the FMU. A peer of the bench is timed as::

    host = HOSTS[name]                      # name in SSP_HOSTS
    why = host.available()                  # None, or "not found" with what installs it
    seconds = host.time_ssp(ssp, stop_time, step, workdir, timeout)
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Iterable, Optional

from . import c_host, ecos, fmpy, libcosim, omsimulator
from .common import Host, Skip, bare_env, compare

#: Every host by name, in table order.
HOSTS: Dict[str, Host] = {m.HOST.name: m.HOST for m in (fmpy, ecos, libcosim, c_host, omsimulator)}
#: The hosts ``check`` has a column for (the reference and those it runs FMUs in), in table order.
CHECK_HOSTS = tuple(name for name, h in HOSTS.items() if h.reference or h.run is not None)
#: The hosts ``bench`` can time on a whole SSP file.
SSP_HOSTS = tuple(name for name, h in HOSTS.items() if h.time_ssp is not None)


@dataclass(frozen=True)
class Found:
    """One host as found on this machine: its ``name``, whether it was ``found``, and a ``detail``.

    The detail is the host's version or program when it was found, and what installs it when not.
    """

    name: str
    found: bool
    detail: str


def find_hosts(names: Optional[Iterable[str]] = None) -> Dict[str, Found]:
    """Which of the hosts ``names`` (default: :data:`CHECK_HOSTS`) this machine has, in that order."""
    out = {}
    for name in CHECK_HOSTS if names is None else names:
        host = HOSTS[name]
        why = host.available()
        out[name] = Found(name, why is None, host.version() if why is None else why)
    return out


def format_hosts(hosts: Dict[str, Found]) -> str:
    """One line: which hosts were found, and what installs the others."""
    found = ", ".join(f"{h.name} ({h.detail})" for h in hosts.values() if h.found)
    missing = "; ".join(f"{h.name}: {h.detail}" for h in hosts.values() if not h.found)
    return f"hosts found: {found or 'none'}" + (f"; not found: {missing}" if missing else "")


#: The markers of the generated host table in docs/guide/checking.md.
TABLE_BEGIN = "<!-- hosts:begin (written from cosim.tools.hosts by write_host_table) -->"
TABLE_END = "<!-- hosts:end -->"


def host_table() -> str:
    """The Markdown table of the hosts (the generated section of docs/guide/hosts.md)."""
    lines = ["| host | FMI versions | `check` agreement with fmpy | `bench` times it on an SSP |",
             "|---|---|---|---|"]
    for name, h in HOSTS.items():
        versions = ", ".join(f"{v}.0" for v in h.fmi_versions)
        checked = h.tolerance if (h.reference or h.run is not None) else "not run by `check`"
        lines.append(f"| `{name}`: {h.label} | {versions} | {checked} | {'yes' if h.time_ssp else 'no'} |")
    return "\n".join(lines) + "\n"


def write_host_table(path) -> None:
    """Write :func:`host_table` between :data:`TABLE_BEGIN` and :data:`TABLE_END` of the Markdown file ``path``."""
    from pathlib import Path

    from ..readme import replace_between_markers

    replace_between_markers(Path(path), host_table(), TABLE_BEGIN, TABLE_END)


__all__ = ["HOSTS", "CHECK_HOSTS", "SSP_HOSTS", "Host", "Found", "Skip", "find_hosts", "format_hosts",
           "host_table", "write_host_table", "TABLE_BEGIN", "TABLE_END", "compare", "bare_env"]
