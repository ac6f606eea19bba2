"""The threshold-plus-connectivity airway on a synthetic tube (analytic length, area and quarter-wave
resonances) and its input checks."""

from __future__ import annotations

import numpy as np
import pytest

from workbench.errors import InputError
from workbench.imaging.airway import air_threshold, inside_air, segment_tract, staircase
from workbench.imaging.volume import Volume

C = 350.0  # m/s, the acoustics' default speed of sound (workbench.acoustics.chain.C_SOUND)
H = 1.5  # mm voxels
R = 6.0  # mm tube radius
Z0, Z1 = 9.0, 81.0  # mm, the tube's ends


def _tube_volume(branch: bool = False) -> Volume:
    """A block of soft tissue (1000) in air (0) holding a vertical air tube of radius R from Z0 to Z1 on
    the axis x = y = 30 mm, the wall at half-maximum (a linear ramp one voxel wide); ``branch``: a
    dead-end side tube of radius 4 mm along +x from the axis at z = 45 mm, 22 mm long."""
    n = (40, 40, 60)
    idx = np.stack(np.meshgrid(*[np.arange(k) for k in n], indexing="ij"), axis=-1).astype(float)
    p = idx * H
    d = np.hypot(p[..., 0] - 30.0, p[..., 1] - 30.0)
    dist = np.where((p[..., 2] >= Z0) & (p[..., 2] <= Z1), d - R,
                    np.maximum(d - R, np.minimum(np.abs(p[..., 2] - Z0), np.abs(p[..., 2] - Z1))))
    if branch:
        db = np.hypot(p[..., 1] - 30.0, p[..., 2] - 45.0) - 4.0
        db = np.where((p[..., 0] >= 30.0) & (p[..., 0] <= 52.0), db, np.inf)
        dist = np.minimum(dist, db)
    data = 1000.0 * np.clip(dist / H + 0.5, 0.0, 1.0)
    edge = np.zeros(n, dtype=bool)
    edge[:3], edge[-3:], edge[:, :3], edge[:, -3:] = True, True, True, True
    data[edge] = 0.0  # the air around the body
    aff = np.diag([H, H, H, 1.0])
    return Volume(data, aff)


GLOTTIS = np.array([30.0, 30.0, Z0 + 1.5])
LIPS = np.array([30.0, 30.0, Z1 - 1.5])


def test_threshold_is_half_way_between_air_and_tissue():
    v = _tube_volume()
    assert air_threshold(v) == pytest.approx(500.0, abs=1000.0 / 64)  # one histogram bin
    air = inside_air(v, 500.0)
    assert not air[0, 0, 0]  # the air around the body is not airway
    assert air[20, 20, 30]


def test_tube_length_area_and_volume_match_the_geometry():
    v = _tube_volume()
    seg = segment_tract(v, LIPS, GLOTTIS)
    # the path runs straight up the axis between the snapped seeds
    assert seg.length_mm == pytest.approx(LIPS[2] - GLOTTIS[2], abs=H)
    assert np.allclose(seg.path[:, :2], 30.0)
    # the tract holds the tube between the seeds' levels (and the detour reaches below / above them)
    lab = seg.label.data.astype(bool)
    z = np.nonzero(lab.any(axis=(0, 1)))[0] * H
    area_vox = lab.sum(axis=(0, 1))[int(45 / H)] * H * H
    assert area_vox == pytest.approx(np.pi * R**2, rel=0.12)
    assert z.min() <= GLOTTIS[2] and z.max() >= LIPS[2]


def test_tube_resonances_are_quarter_wave_in_both_models():
    from workbench.imaging.airway_acoustics import tract_acoustics

    v = _tube_volume()
    seg = segment_tract(v, LIPS, GLOTTIS)
    ac = tract_acoustics(seg, v, h=0.0025, n=3)
    length = ac.length  # between the two cut planes, 3 mm inside each seed
    assert length * 1e3 == pytest.approx(LIPS[2] - GLOTTIS[2] - 6.0, abs=1.0)
    # the iso-surface at half-maximum, lightly smoothed: the section within 5 % of the cylinder's
    assert np.median(ac.areas) == pytest.approx(np.pi * (R * 1e-3) ** 2, rel=0.05)
    quarter = (2 * np.arange(1, 4) - 1) * C / (4 * length)
    assert np.allclose(ac.webster["closed"], quarter, rtol=0.01)
    assert np.allclose(ac.helmholtz["closed"], quarter, rtol=0.01)
    # the closed surface's volume is the cylinder's
    assert ac.surface_volume == pytest.approx(np.pi * (R * 1e-3) ** 2 * length, rel=0.05)


def test_a_side_branch_falls_off_by_the_detour_rule():
    v = _tube_volume(branch=True)
    seg = segment_tract(v, LIPS, GLOTTIS, detour_mm=12.0)
    lab = seg.label.data.astype(bool)
    x = np.nonzero(lab.any(axis=(1, 2)))[0] * H
    # a branch voxel at depth w past the tube's wall costs a detour of about 2 w (in and out again)
    assert 30.0 + R + 0.5 * 12.0 - 2 * H <= x.max() <= 30.0 + R + 0.5 * 12.0 + H
    assert seg.air[int(50 / H), 20, int(45 / H)]  # the branch's end is air of the same component
    wide = segment_tract(v, LIPS, GLOTTIS, detour_mm=60.0)
    assert wide.label.data.astype(bool).any(axis=(1, 2)).nonzero()[0].max() * H >= 50.0


def test_staircase_is_face_connected():
    chain = np.array([[0, 0, 0], [1, 1, 1], [2, 1, 0]])
    st = staircase(chain)
    assert {tuple(r) for r in chain} <= {tuple(r) for r in st}
    # every voxel has a face neighbour in the set
    for r in st:
        d = np.abs(st - r).sum(axis=1)
        assert np.any(d == 1)


def test_bad_seeds_and_options_are_named():
    v = _tube_volume()
    with pytest.raises(InputError, match="lips"):
        segment_tract(v, np.array([5.0, 5.0, 45.0]), GLOTTIS)  # inside tissue, 19 mm from the tube's air
    with pytest.raises(InputError, match="detour"):
        segment_tract(v, LIPS, GLOTTIS, detour_mm=0.0)
    with pytest.raises(InputError, match="darkness"):
        segment_tract(v, LIPS, GLOTTIS, darkness=-1.0)
    with pytest.raises(InputError, match="contrast"):
        air_threshold(Volume(np.ones((4, 4, 4)), np.eye(4)))


def test_cli_names_a_bad_seed_and_writes_nothing(tmp_path, capsys):
    from workbench.cli import main
    from workbench.imaging.io import write_volume

    src = write_volume(_tube_volume(), tmp_path / "tube.nii.gz")
    out = tmp_path / "out"
    rc = main(["airway", "segment", str(src), "--out", str(out), "--lips", "5", "5", "45"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "airway segment" in err and "lips" in err and "no air voxel within 10 mm" in err
    assert not out.exists()
    rc = main(["airway", "segment", str(src), "--out", str(out), "--lips", *map(str, LIPS), "--mesh-size", "0"])
    assert rc == 2 and "--mesh-size" in capsys.readouterr().err
