"""Acquisition simulation: slab averaging (analytic step edge, attenuation), Rician noise, reconstruction."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from workbench.imaging.phantom import render


def test_slab_average_of_a_step_edge_is_the_analytic_ramp() -> None:
    n = 40
    edge = 17  # voxels 0..16 are 0, 17.. are 1: the step lies at index 16.5
    img = np.zeros((2, 3, n), dtype=np.float32)
    img[..., edge:] = 1.0
    width = 3.0 / 0.94
    centres = np.linspace(8.0, 26.0, 71)
    out = render.slab_average(img, 2, centres, width)
    expected = np.clip((centres + width / 2 - (edge - 0.5)) / width, 0.0, 1.0)
    assert out.shape == (2, 3, len(centres))
    np.testing.assert_allclose(out[0, 0], expected, atol=1e-6)
    np.testing.assert_allclose(out[1, 2], expected, atol=1e-6)
    # the edge is spread over the slab width: 10 %..90 % rise distance = 0.8 * width
    rise = centres[np.argmax(out[0, 0] >= 0.9)] - centres[np.argmax(out[0, 0] >= 0.1)]
    assert rise == pytest.approx(0.8 * width, abs=centres[1] - centres[0] + 1e-9)


def test_slab_average_attenuates_high_frequencies_like_a_box_filter() -> None:
    # second method: brute-force integration of the piecewise-constant image over each slab
    n = 64
    i = np.arange(n)
    width = 3.0 / 0.94
    centres = np.arange(10.0, 50.0, 1.37)
    for period in (4.0, 16.0):
        line = np.cos(2 * np.pi * i / period).astype(np.float32)
        out = render.slab_average(line[None, None, :], 2, centres, width)[0, 0]
        t = centres[:, None] + (np.arange(20000)[None, :] + 0.5) / 20000 * width - width / 2
        brute = line[np.clip(np.floor(t + 0.5).astype(int), 0, n - 1)].mean(axis=1)
        np.testing.assert_allclose(out, brute, atol=2e-4)
    short = render.slab_average(np.cos(2 * np.pi * i / 4.0)[None, None, :], 2, centres, width)[0, 0]
    long = render.slab_average(np.cos(2 * np.pi * i / 16.0)[None, None, :], 2, centres, width)[0, 0]
    # box filter of width w: |sinc(w / period)| = 0.24 at a 4-voxel period, 0.87 at 16 voxels
    assert np.abs(short).max() < 0.3 < 0.8 < np.abs(long).max()


def test_rician_noise_on_zero_signal_is_rayleigh() -> None:
    sigma = 3.0
    out = render.rician(np.zeros((100, 100, 40), dtype=np.float32), sigma, np.random.default_rng(5))
    mean, sd = float(out.mean()), float(out.std())
    assert mean == pytest.approx(sigma * np.sqrt(np.pi / 2), rel=0.01)
    assert mean / sd == pytest.approx(np.sqrt(np.pi / 2) / np.sqrt(2 - np.pi / 2), rel=0.01)  # 1.913
    # on a strong signal the noise becomes nearly Gaussian with the same sigma
    strong = render.rician(np.full((100, 100, 40), 100.0, dtype=np.float32), sigma, np.random.default_rng(6))
    assert float(strong.std()) == pytest.approx(sigma, rel=0.02)
    assert float(strong.mean()) == pytest.approx(100.0 + sigma**2 / 200.0, abs=0.05)


def test_subject_stack_background_is_rayleigh(small_subject) -> None:
    desc = small_subject.description["acquisition"]
    sigma = desc["noise_sigma_scanner_units"]
    axial = small_subject.stacks[2].data
    air = small_subject.tissues.data == 0
    # voxel columns that are air along the whole slice axis have zero signal in every slice
    column_air = ndimage.binary_erosion(air.all(axis=2), iterations=3)
    bg = axial[column_air]
    assert bg.size > 2000
    ratio = float(bg.mean() / bg.std())
    assert ratio == pytest.approx(1.913, rel=0.04)
    assert float(bg.mean()) == pytest.approx(sigma * np.sqrt(np.pi / 2), rel=0.04)


def test_stack_geometry(small_subject) -> None:
    for st, axis in zip(small_subject.stacks, range(3)):
        sp = st.spacing
        assert sp[axis] == pytest.approx(3.0)
        assert [s for d, s in enumerate(sp) if d != axis] == pytest.approx([2.0, 2.0])
        # the stack's slices lie inside the isotropic grid and its centre coincides with the grid's
        lo, hi = st.bounds()
        glo, ghi = small_subject.image.bounds()
        assert np.all(lo >= glo - 1e-6) and np.all(hi <= ghi + 1e-6)
        np.testing.assert_allclose((lo + hi) / 2, (glo + ghi) / 2, atol=1e-6)


def _blob(n: int = 36) -> np.ndarray:
    g = np.indices((n, n, n)).astype(np.float32) - n / 2
    r = np.sqrt((g[0] / 9) ** 2 + (g[1] / 12) ** 2 + (g[2] / 7) ** 2)
    img = (r < 1).astype(np.float32) + 0.5 * (np.sqrt(((g[0] - 3) / 3) ** 2 + (g[1] / 4) ** 2 + (g[2] / 3) ** 2) < 1)
    return img


def test_reconstruction_beats_single_stacks_and_backprojection_helps() -> None:
    obj = _blob()
    stacks = [render.acquire_stack(obj, a, 0.94, 3.0, 3.0, 0.0, None) for a in range(3)]
    err = {}
    for it in (0, 3):
        rec = render.reconstruct(stacks, obj.shape, iterations=it)
        err[it] = float(np.sqrt(np.mean((rec - obj) ** 2)))
    singles = [float(np.sqrt(np.mean((render.upsample(s.data, s.axis, s.centres, obj.shape[s.axis]) - obj) ** 2)))
               for s in stacks]
    assert err[0] < min(singles)
    assert err[3] < 0.9 * err[0]
