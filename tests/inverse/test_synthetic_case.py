"""The built-in synthetic inverse case on the generic model, shortened (the full 26-frame case is the bench)."""

from __future__ import annotations

import numpy as np
import pytest

from workbench.inverse.run import run_synthetic
from workbench.inverse.synthetic import activation_pattern, fields_from_nodes


def test_fields_reproduce_node_displacements_at_the_nodes():
    rng = np.random.default_rng(0)
    rest = rng.uniform(-10, 10, size=(200, 3))
    paths = np.stack([rest, rest + [1.0, -0.5, 0.25]])
    s = fields_from_nodes(rest, paths, spacing=2.0)
    inner = rest[np.linalg.norm(rest, axis=1) < 6]
    assert np.allclose(s.sample(1, inner), [1.0, -0.5, 0.25], atol=1e-9)  # a uniform shift is linear


def test_pattern_peaks_where_stated():
    t = np.arange(26) * 0.036
    p = activation_pattern(t)
    assert int(np.argmax(p["GGP"])) == 16 and np.isclose(p["GGP"].max(), 0.15)


@pytest.mark.slow
def test_short_synthetic_case_is_recovered():
    pattern = {"GGP": (0.15, 5.0, 1.5), "STY": (0.10, 2.5, 1.2), "SL": (0.10, 6.5, 1.2)}
    rep = run_synthetic(controls=("GGP", "STY", "SL", "HG"), n_frames=8, pattern=pattern, iterations=2)
    assert rep.tracking_mean <= 0.5  # mm (issue target for the full case)
    assert rep.activation_rmse <= 0.03
    assert rep.per_control_rmse["HG"] < 0.02  # not driven: estimated near zero
    assert rep.result.activations[:, rep.controls.index("GGP")].max() > 0.1
