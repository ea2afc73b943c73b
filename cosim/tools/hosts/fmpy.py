"""fmpy: the host ``check`` compares every other host with (always there: a dependency).

Its run is made by ``check``'s child process beside the dynamic checks,
through the engine's instances (:mod:`cosim.engine.instance2`,
:mod:`cosim.engine.instance3`), which drive fmpy's ``FMU2Slave`` and
``FMU3Slave``.
"""
from __future__ import annotations

from .common import Host, package_version

HOST = Host(name="fmpy", label="fmpy", fmi_versions=(2, 3), available=lambda: None,
            version=lambda: f"fmpy {package_version('fmpy')}",
            tolerance="the reference; our master is bit-identical to it", reference=True)
