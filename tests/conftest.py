"""Shared fixtures: the project's FMUs, built once per test session."""
from __future__ import annotations

import pytest

from cosim.fmi.export import build_all


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    """Folder holding every FMU of the project, freshly built for this session."""
    out = tmp_path_factory.mktemp("fmus")
    build_all(out)
    return out


@pytest.fixture(scope="session")
def plant_fmu(fmu_dir):
    return fmu_dir / "FlexibleJointRobot.fmu"
