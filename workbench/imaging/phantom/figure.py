"""Picture of a generated subject: axial, coronal and sagittal slices with the ground-truth tongue contour."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from workbench.errors import InputError
from workbench.imaging.slices import Slice, extract_slice
from workbench.imaging.volume import Volume
from workbench.imaging.window import default_window
from workbench.types import StrPath

#: (axis name, label at the top, bottom, left, right of the image) per the slice orientation table.
_VIEWS = (
    ("axial", "A", "P", "R", "L"),
    ("coronal", "S", "I", "R", "L"),
    ("sagittal", "S", "I", "A", "P"),
)


def contour_segments(vertices: np.ndarray, faces: np.ndarray, sl: Slice) -> np.ndarray:
    """(s, 2, 2) pixel (row, col) end points of the surface's intersection with the slice plane."""
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    origin = sl.origin
    lines = trimesh.intersections.mesh_plane(mesh, sl.normal, origin)
    if len(lines) == 0:
        return np.zeros((0, 2, 2))
    px = sl.world_to_pixel(np.asarray(lines).reshape(-1, 3))
    return px.reshape(-1, 2, 2)


def save_subject_figure(image: Volume, vertices: np.ndarray, faces: np.ndarray, path: StrPath,
                        world_point: np.ndarray | None = None, title: str = "", dpi: int = 90) -> Path:
    """Writes a PNG: the three orthogonal slices through ``world_point`` (default: the tongue's centroid)
    with the surface's contour in red. Returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    out = Path(path)
    if not out.parent.is_dir():
        raise InputError("the folder of the output picture does not exist", out)
    point = np.mean(vertices, axis=0) if world_point is None else np.asarray(world_point, dtype=np.float64)
    level, width = default_window(image)
    fig, axes = plt.subplots(1, 3, figsize=(12, 4.4))
    for ax, (name, top, bottom, left, right) in zip(axes, _VIEWS):
        sl = extract_slice(image, name, point)
        ax.imshow(sl.image, cmap="gray", vmin=level - width / 2, vmax=level + width / 2, interpolation="nearest")
        seg = contour_segments(vertices, faces, sl)
        if len(seg):
            ax.add_collection(LineCollection(list(seg[:, :, ::-1]), colors="red", linewidths=1.0))
        ax.set_title(f"{name} ({'xyz'[_axis_index(name)]} = {sl.position:.1f} mm)", fontsize=10)
        ax.set_xticks([])
        ax.set_yticks([])
        h, w = sl.shape
        style = {"color": "yellow", "fontsize": 9, "ha": "center", "va": "center"}
        ax.text(w / 2, 4, top, **style)
        ax.text(w / 2, h - 5, bottom, **style)
        ax.text(4, h / 2, left, **style)
        ax.text(w - 5, h / 2, right, **style)
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    tmp = out.with_name(f".{out.stem}.tmp.png")
    try:
        fig.savefig(tmp, dpi=dpi)
        tmp.replace(out)
    finally:
        plt.close(fig)
        if tmp.exists():
            tmp.unlink()
    return out


def _axis_index(name: str) -> int:
    return {"sagittal": 0, "coronal": 1, "axial": 2}[name]


def save_cohort_montage(entries: list, path: StrPath, axis: str = "sagittal", dpi: int = 50) -> Path:
    """Writes a PNG with one ``axis`` slice per subject through its tongue's centroid, contour in red.

    ``entries``: :class:`~workbench.imaging.phantom.cohort.CohortEntry` items (read with the workbench's
    readers). Shows how tongue, pose, jaw, palate and contrast vary across the cohort.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    from workbench.imaging.io import read_surface, read_volume

    out = Path(path)
    if not out.parent.is_dir():
        raise InputError("the folder of the output picture does not exist", out)
    if not entries:
        raise InputError("the cohort holds no subjects", "cohort")
    cols = min(6, len(entries))
    rows = int(np.ceil(len(entries) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(2.3 * cols, 2.3 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.set_axis_off()
    for ax, e in zip(axes.ravel(), entries):
        image = read_volume(e.image)
        v, f = read_surface(e.surface)
        sl = extract_slice(image, axis, np.mean(v, axis=0))
        level, width = default_window(image)
        ax.imshow(sl.image, cmap="gray", vmin=level - width / 2, vmax=level + width / 2, interpolation="nearest")
        seg = contour_segments(v, f, sl)
        if len(seg):
            ax.add_collection(LineCollection(list(seg[:, :, ::-1]), colors="red", linewidths=0.7))
        ax.set_title(e.id, fontsize=8)
    fig.suptitle(f"{axis} slices through each tongue's centroid (red: ground truth)", fontsize=9)
    fig.tight_layout()
    tmp = out.with_name(f".{out.stem}.tmp.png")
    try:
        fig.savefig(tmp, dpi=dpi)
        tmp.replace(out)
    finally:
        plt.close(fig)
        if tmp.exists():
            tmp.unlink()
    return out
