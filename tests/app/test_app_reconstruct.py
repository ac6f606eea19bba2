"""The Load tab rebuilds a target from thick-slice stacks: three 3 mm stacks of a known object, written
as NIfTI, come back as one volume on the object's grid that matches the noise-free object better than
any single stack does; bad input is refused in the tab and leaves what is loaded as it was."""

from __future__ import annotations

import numpy as np
import pytest

from workbench.imaging.io import write_volume
from workbench.imaging.phantom import render
from workbench.imaging.volume import Volume

SHAPE = (48, 52, 44)


def _object() -> np.ndarray:
    """Two nested ellipsoids over a dark background, noise-free, 1 mm voxels (float32)."""
    x, y, z = np.meshgrid(*[np.arange(n, dtype=np.float64) for n in SHAPE], indexing="ij")
    img = np.full(SHAPE, 30.0)
    for (cx, cy, cz), (rx, ry, rz), val in (((24, 26, 22), (16, 18, 13), 120.0), ((20, 22, 20), (6, 7, 5), 220.0)):
        d = np.sqrt(((x - cx) / rx) ** 2 + ((y - cy) / ry) ** 2 + ((z - cz) / rz) ** 2)
        w = np.clip((1.0 - d) * min(rx, ry, rz) + 0.5, 0.0, 1.0)
        img = img * (1.0 - w) + val * w
    return img.astype(np.float32)


def _stack_volume(st: render.Stack) -> Volume:
    a = np.eye(4)
    step = st.centres[1] - st.centres[0]
    a[:3, 3] += a[:3, st.axis] * st.centres[0]
    a[:3, st.axis] *= step
    return Volume(st.data, a)


def _on_object_grid(stack: Volume) -> np.ndarray:
    """A stack sampled at the object's voxel centres (trilinear, nearest at the ends): what a user would
    get by resampling one stack alone."""
    from scipy.ndimage import map_coordinates

    ijk = np.indices(SHAPE).reshape(3, -1).T.astype(np.float64)
    inv = np.linalg.inv(stack.affine)
    idx = ijk @ inv[:3, :3].T + inv[:3, 3]
    return map_coordinates(np.asarray(stack.data, dtype=np.float64), idx.T, order=1, mode="nearest").reshape(SHAPE)


@pytest.fixture(scope="module")
def stack_files(tmp_path_factory):
    obj = _object()
    rng = np.random.default_rng(7)
    d = tmp_path_factory.mktemp("stacks")
    paths, vols = [], []
    for axis, name in enumerate(("sag", "cor", "ax")):
        v = _stack_volume(render.acquire_stack(obj, axis, 1.0, 3.0, 3.0, 3.0, rng))
        paths.append(write_volume(v, d / f"{name}.nii.gz"))
        vols.append(v)
    return obj, paths, vols


def test_load_tab_rebuilds_a_target_from_stacks(stack_files, tmp_path):
    from workbench.app.view import WorkbenchApp

    obj, paths, vols = stack_files
    app = WorkbenchApp(port=0, work_dir=tmp_path)
    try:
        load = app.load_panel
        load.stack_paths.value = str(paths[0])  # one stack is not enough
        load._guard(lambda: load.load_target_stacks(load.stack_paths.value), busy="rebuilding")
        assert "Not done" in load.message.content and "two stacks" in load.message.content
        assert app.state.target is None
        load.stack_paths.value = f"{paths[0]}, {tmp_path / 'missing.nii.gz'}"
        load._guard(lambda: load.load_target_stacks(load.stack_paths.value), busy="rebuilding")
        assert "Not done" in load.message.content and app.state.target is None

        load.stack_paths.value = ", ".join(str(p) for p in paths)
        load._guard(lambda: load.load_target_stacks(load.stack_paths.value), busy="rebuilding")
        tgt = app.state.target
        assert tgt is not None, load.message.content
        assert "rebuilt from 3 stacks" in load.message.content
        assert "Target: 3 stacks rebuilt" in load.loaded_summary()
        assert np.allclose(np.asarray(tgt.spacing), 1.0)
        # the session refers to a kept NIfTI copy of the rebuilt volume
        kept = list((tmp_path / "uploads").glob("target-reconstructed*.nii.gz"))
        assert len(kept) == 1
        # against the noise-free object, on the object's grid: better than every single stack
        rec = _on_object_grid(tgt)
        core = (slice(4, -4),) * 3
        err = float(np.sqrt(np.mean((rec[core] - obj[core]) ** 2)))
        singles = [float(np.sqrt(np.mean((_on_object_grid(v)[core] - obj[core]) ** 2))) for v in vols]
        assert err < min(singles), (err, singles)
    finally:
        app.stop()
