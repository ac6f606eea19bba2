"""Honesty check: plain intensity-based atlas registration must not solve the cohort.

The thesis' interactive method reaches a Dice of 90.4 % on real MRI (intra-rater ceiling 91 %). If an
affine + B-spline registration driven by mutual information alone, with nearest-neighbour label transfer,
reached 90 % here, the cohort would lack what makes real tongue MRI hard (neighbours that look like the
tongue and vary independently of it). The registration must still do real work: it has to beat the
overlap of the unregistered labels clearly, which a broken pipeline (wrong axes, wrong transform
direction) does not.
"""

from __future__ import annotations

import pytest

from workbench.imaging.phantom import generate_subject
from workbench.imaging.phantom.atlas import register_labels
from workbench.imaging.phantom.cohort import subject_seed


@pytest.mark.slow
def test_atlas_registration_does_not_solve_the_cohort() -> None:
    a = generate_subject("M01", "male", subject_seed(0, "M01"), spacing=3.0)
    b = generate_subject("M02", "male", subject_seed(0, "M02"), spacing=3.0)
    res = register_labels(a.image, a.labels, b.image, b.labels, iterations=8)
    assert res.warped_labels.shape == b.labels.shape
    assert res.dice < 0.90
    assert res.affine_dice < 0.90
    assert max(res.dice, res.affine_dice) > res.identity_dice + 0.1
    assert res.dice > 0.6
