"""Fixtures of the app tests: one headless Chromium for all browser tests of a module."""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from typing import Any

import pytest


@pytest.fixture(scope="module")
def chromium(tmp_path_factory) -> Iterator[Any]:
    """A persistent headless Chromium context (skips where Chromium or Playwright is absent)."""
    from app_browser import CHROMIUM, FLAGS, VIEWPORT

    if not (os.path.exists(CHROMIUM) or shutil.which("chromium")):
        pytest.skip("chromium is not installed")
    sync_api = pytest.importorskip("playwright.sync_api")
    pw = sync_api.sync_playwright().start()
    try:
        ctx = pw.chromium.launch_persistent_context(
            str(tmp_path_factory.mktemp("chromium")),
            executable_path=CHROMIUM,
            headless=True,
            args=FLAGS,
            viewport=VIEWPORT,
        )
        try:
            yield ctx
        finally:
            ctx.close()
    finally:
        pw.stop()


@pytest.fixture(scope="session")
def blob_files(tmp_path_factory) -> dict[str, Any]:
    """A small synthetic (source, target) pair written as files: NIfTI images and labels, PLY surfaces."""
    from workbench.imaging.io import write_surface, write_volume
    from workbench.segmentation.synthetic import blob_pair

    d = tmp_path_factory.mktemp("blobs")
    src, tgt = blob_pair(0, "small")
    out: dict[str, Any] = {"source_subject": src, "target_subject": tgt}
    for role, s in (("source", src), ("target", tgt)):
        write_volume(s.image, d / f"{role}.nii.gz")
        write_volume(s.labels, d / f"{role}_labels.nii.gz")
        write_surface(s.vertices, s.faces, d / f"{role}.ply")
        out[role] = {
            "image": d / f"{role}.nii.gz",
            "labels": d / f"{role}_labels.nii.gz",
            "surface": d / f"{role}.ply",
        }
    return out


@pytest.fixture(scope="session")
def phantom_files(tmp_path_factory) -> dict[str, Any]:
    """A small generated target (F01) and source (M01) subject as files (2 mm voxels, for speed)."""
    from workbench.app.demo import prepare_subjects

    return prepare_subjects(tmp_path_factory.mktemp("phantoms"), spacing=2.0)
