"""Mid-sagittal plots of simulations (matplotlib, files only): tongue contours against the neutral posture
(like thesis Figures 3.10 and 3.11) and jaw opening / closing with the bones (Figure 3.25).

Axes are in millimetres: horizontal = anterior (+y, RAS+), vertical = superior (+z).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from workbench.anatomy.model import TongueJawModel
from workbench.anatomy.simulate import SimulationResult
from workbench.types import FloatArray, StrPath


def contour(result: SimulationResult, frame: int = -1) -> FloatArray:
    """(c, 2) mid-sagittal tongue contour (y, z) in mm at ``frame``."""
    x = result.nodes[frame, result.contour_nodes]
    return x[:, 1:3] * 1e3


def body_section(model: TongueJawModel, body: str, R: np.ndarray | None = None, t: np.ndarray | None = None,
                 x_plane: float = 0.0) -> list[FloatArray]:
    """Segments (2, 2) (y, z) in mm of the body surface cut by the plane x = ``x_plane`` (m), after the
    rest-to-current transform ``x = R x0 + t`` (open surfaces work too)."""
    import trimesh
    from trimesh.intersections import mesh_plane

    b = model.body(body)
    v = b.vertices if R is None else b.vertices @ np.asarray(R).T + np.asarray(t)
    try:
        segs = mesh_plane(trimesh.Trimesh(v, b.faces, process=False), plane_normal=[1.0, 0.0, 0.0], plane_origin=[x_plane, 0.0, 0.0])
    except (ValueError, IndexError):
        return []
    return [np.asarray(s)[:, 1:3] * 1e3 for s in segs]


def _attachment_dots(ax: object, model: TongueJawModel, result: SimulationResult, frame: int) -> None:
    x = result.nodes[frame]
    mid = np.abs(model.mesh.nodes[:, 0]) < 1e-4
    for body, color in (("mandible", "red"), ("hyoid", "blue")):
        idx = model.attachments.get(body, np.zeros(0, dtype=np.int64))
        idx = idx[mid[idx]] if len(idx) else idx
        if len(idx):
            ax.plot(x[idx, 1] * 1e3, x[idx, 2] * 1e3, ".", color=color, ms=4)  # type: ignore[attr-defined]


def plot_contours(model: TongueJawModel, results: Mapping[str, SimulationResult], path: StrPath,
                  ncols: int = 4, title: str | None = None) -> Path:
    """Grid of panels, one per result: neutral contour dashed, activated contour solid, attachments as dots
    (red mandible, blue hyoid)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(results)
    ncols = max(1, min(ncols, n))
    nrows = int(np.ceil(n / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(2.6 * ncols, 2.4 * nrows), squeeze=False)
    allc = np.vstack([np.vstack([contour(r, 0), contour(r, -1)]) for r in results.values()])
    lo, hi = allc.min(axis=0) - 4, allc.max(axis=0) + 4
    for ax, (label, r) in zip(axes.ravel(), results.items()):
        c0, c1 = contour(r, 0), contour(r, -1)
        ax.plot(c0[:, 0], c0[:, 1], "--", color="0.5", lw=1)
        ax.plot(c1[:, 0], c1[:, 1], "-", color="k", lw=1.4)
        _attachment_dots(ax, model, r, -1)
        ax.set_title(label, fontsize=9)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.tick_params(labelsize=6)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_jaw(model: TongueJawModel, results: Mapping[str, SimulationResult], path: StrPath,
             frames: Sequence[int] | None = None) -> Path:
    """Panels of the mid-sagittal tongue contour, mandible, maxilla and hyoid sections (Figure 3.25 style);
    the neutral posture dashed in every panel."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"mandible": "tab:orange", "maxilla": "tab:green", "hyoid": "tab:blue"}
    n = len(results)
    fig, axes = plt.subplots(1, n, figsize=(3.4 * n, 3.4), squeeze=False)
    first = next(iter(results.values()))
    for k, (ax, (label, r)) in enumerate(zip(axes.ravel(), results.items())):
        f = -1 if frames is None else frames[k]
        c0 = contour(first, 0)
        ax.plot(c0[:, 0], c0[:, 1], "--", color="0.6", lw=0.8)
        for b in model.bodies:
            for seg in body_section(model, b.name):
                ax.plot(seg[:, 0], seg[:, 1], "--", color="0.6", lw=0.6)
            R, t = np.eye(3), np.zeros(3)
            if b.name in r.body_names:
                i = r.body_names.index(b.name)
                R, t = r.body_R[f, i], r.body_t[f, i]
            for seg in body_section(model, b.name, R, t):
                ax.plot(seg[:, 0], seg[:, 1], "-", color=colours.get(b.name, "k"), lw=1.2)
        c1 = contour(r, f)
        ax.plot(c1[:, 0], c1[:, 1], "-", color="tab:red", lw=1.4)
        gap = ""
        if "upper_incisor" in r.landmarks and "lower_incisor" in r.landmarks:
            g = np.linalg.norm(r.landmarks["upper_incisor"][f] - r.landmarks["lower_incisor"][f]) * 1e3
            gap = f" (incisor gap {g:.1f} mm)"
        ax.set_title(label + gap, fontsize=9)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=6)
    handles = [plt.Line2D([], [], color=c, label=n) for n, c in colours.items()]
    handles.append(plt.Line2D([], [], color="tab:red", label="tongue"))
    axes.ravel()[0].legend(handles=handles, fontsize=6, loc="upper right")
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
