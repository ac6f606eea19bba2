"""Fixtures of the modelling tests: the built-in generic tongue as an editable model (mm)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def generic():
    """A fresh editable model of the built-in generic tongue (504 elements) per test module."""
    from workbench.meshing.subject import load_generic
    from workbench.modelling import from_tongue_model

    return from_tongue_model(load_generic("builtin"))
