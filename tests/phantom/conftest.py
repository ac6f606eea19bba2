"""Small generated subjects shared by the phantom tests (coarse 2 mm grid: fast, same anatomy)."""

from __future__ import annotations

import pytest

from workbench.imaging.phantom import PhantomSubject, generate_subject

SMALL = {"spacing": 2.0}


@pytest.fixture(scope="session")
def small_subject() -> PhantomSubject:
    return generate_subject("M01", "male", 11, **SMALL)


@pytest.fixture(scope="session")
def small_female() -> PhantomSubject:
    return generate_subject("F01", "female", 12, **SMALL)
