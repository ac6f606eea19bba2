"""Shared fixtures: paths to ../shared data (skipped cleanly where absent) and small generated inputs."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
ARTISYNTH = SHARED / "data" / "artisynth"
CT_HEADSQ = SHARED / "data" / "ct-headsq" / "dicom"


@pytest.fixture(scope="session")
def artisynth_dir() -> Path:
    if not (ARTISYNTH / "models" / "tongue3d").is_dir():
        pytest.skip("../shared/data/artisynth is absent")
    return ARTISYNTH


@pytest.fixture(scope="session")
def ct_headsq_dir() -> Path:
    if not CT_HEADSQ.is_dir():
        pytest.skip("../shared/data/ct-headsq is absent")
    return CT_HEADSQ
