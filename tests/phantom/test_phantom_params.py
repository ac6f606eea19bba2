"""Generator statistics: the surroundings vary independently of the tongue; male tongues are larger."""

from __future__ import annotations

import numpy as np

from workbench.imaging.phantom.anatomy import Oropharynx
from workbench.imaging.phantom.params import sample_parameters


def _features(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    tongue, around, group = [], [], []
    for i in range(n):
        g = "male" if i % 2 == 0 else "female"
        p = sample_parameters(f"S{i}", g, 1000 + i)
        t = p.tongue
        amp = np.linalg.norm(np.asarray(t.warp_amplitude), axis=0)
        tongue.append(np.concatenate([t.scale, t.offset, [t.dorsum, t.root_shift], amp]))
        around.append(np.concatenate([p.surroundings.vector(), [p.acquisition.bias_strength,
                                                                p.acquisition.noise_sigma]]))
        group.append(g == "male")
    return np.array(tongue), np.array(around), np.array(group)


def test_surroundings_are_uncorrelated_with_tongue_shape() -> None:
    n = 600
    tongue, around, group = _features(n)
    z_t = (tongue - tongue.mean(0)) / tongue.std(0)
    z_a = (around - around.mean(0)) / around.std(0)
    corr = z_t.T @ z_a / n  # (tongue features, surrounding features) Pearson correlations
    # under independence each r ~ N(0, 1/n); 4.5 / sqrt(n) bounds the largest of ~170 pairs
    assert np.abs(corr).max() < 4.5 / np.sqrt(n)
    # and the surroundings do not depend on the group, while the tongue's size does
    diff = (around[group].mean(0) - around[~group].mean(0)) / (around.std(0) * np.sqrt(4 / n))
    assert np.abs(diff).max() < 4.0
    size = np.prod(tongue[:, :3], axis=1)
    assert size[group].mean() > 1.25 * size[~group].mean()


def test_same_seed_same_parameters_and_streams_are_separate() -> None:
    a = sample_parameters("M01", "male", 7)
    b = sample_parameters("M01", "male", 7)
    assert a == b
    # the group changes the tongue only: surroundings and acquisition are the same for the same seed
    f = sample_parameters("F01", "female", 7)
    assert f.surroundings == a.surroundings
    assert f.acquisition == a.acquisition
    assert f.tongue != a.tongue


def test_male_tongues_are_larger_in_volume() -> None:
    g = np.arange(-45.0, 45.0, 2.5)
    x, y, z = np.meshgrid(g, g + 5.0, g - 10.0, indexing="ij")
    vols = {"male": [], "female": []}
    for i in range(8):
        for grp in vols:
            d = Oropharynx(sample_parameters("S", grp, 50 + i)).tongue_raw(x, y, z)
            vols[grp].append(float((d < 0).sum() * 2.5**3))
    ratio = np.mean(vols["male"]) / np.mean(vols["female"])
    assert 1.2 < ratio < 1.6  # about (1 / 0.9)^3 = 1.37
