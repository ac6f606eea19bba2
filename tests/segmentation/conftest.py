"""Shared fixtures of the segmentation tests."""

from __future__ import annotations

import pytest

from workbench.segmentation.synthetic import blob_subject


@pytest.fixture(scope="module")
def blob_case():
    """Source, target and three training blob subjects (40 x 40 x 36 voxels of 1 mm), differing in their
    semi-axes (mm); the training subjects only in length along x."""
    src = blob_subject((40, 40, 36), 1.0, (10.0, 8.0, 7.0), seed=0)
    tgt = blob_subject((40, 40, 36), 1.0, (11.5, 7.5, 6.5), (1.0, 0.5, 0.0), seed=1)
    others = [blob_subject((40, 40, 36), 1.0, ax, seed=2 + i)
              for i, ax in enumerate([(11.0, 8.0, 7.0), (12.0, 8.0, 7.0), (13.0, 8.0, 7.0)])]
    return src, tgt, others


@pytest.fixture
def replay_with_prior(tmp_path):
    """A function (model, prior, src, target, name) -> (replayed model, session path): saves ``prior`` beside
    the session as ``name.prior.npz``, records it as the session's prior, saves the session ``name.json``
    and replays it headlessly from the source blob's image and surface and ``target``."""
    from workbench.sessions.replay import replay

    def run(model, prior, src, target, name="session"):
        prior.save(tmp_path / f"{name}.prior.npz")
        model._inputs_desc["prior"] = {"path": f"{name}.prior.npz"}
        path = tmp_path / f"{name}.json"
        model.save_session(path)
        got = replay(path, inputs={"source_image": src.image, "source_surface": (src.vertices, src.faces),
                                   "target": target})
        return got, path

    return run
