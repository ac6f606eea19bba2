"""Figure of an airway's air volume: mid-sagittal section of the tetrahedral mesh with its boundary
conditions and the pressure (velocity-potential) patterns of the lowest Helmholtz modes."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from workbench.acoustics.airresonance import AirwayResonances
from workbench.acoustics.airvolume import GLOTTIS, MOUTH


def plot_air_volume(results: dict[str, AirwayResonances], path: str | Path, *, n_modes: int = 3) -> None:
    """One row per airway (label -> result), columns = the ``n_modes`` lowest modes; saved as PNG.

    Each panel shows, in the mid-sagittal plane x = 0 (y anterior to the right, z up, mm), the outline of
    the closed surface, the mesh nodes within half a tetrahedron of the plane coloured by the mode's
    potential (red and blue of opposite sign, zero at the mouth), the mouth cap (Dirichlet, green) and
    the glottis cap (orange).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import trimesh
    from matplotlib.collections import LineCollection

    rows = list(results.items())
    fig, axes = plt.subplots(len(rows), n_modes, figsize=(3.6 * n_modes, 3.4 * len(rows)), squeeze=False)
    for r, (label, res) in enumerate(rows):
        closed, mesh = res.closed, res.mesh
        x0 = float(np.median(closed.vertices[:, 0]))
        surf = trimesh.Trimesh(closed.vertices, closed.faces, process=False)
        seg = trimesh.intersections.mesh_plane(surf, [1.0, 0.0, 0.0], [x0, 0.0, 0.0]) * 1e3
        caps = {}
        for lab in (GLOTTIS, MOUTH):
            sub = trimesh.Trimesh(closed.vertices, closed.faces[closed.labels == lab], process=False)
            caps[lab] = trimesh.intersections.mesh_plane(sub, [1.0, 0.0, 0.0], [x0, 0.0, 0.0]) * 1e3
        p = mesh.nodes[mesh.tets]
        h = float(np.median(np.linalg.norm(p[:, 1] - p[:, 0], axis=1)))
        near = np.abs(mesh.nodes[:, 0] - x0) < 0.5 * h
        for j in range(min(n_modes, res.modes.shape[1])):
            ax = axes[r, j]
            mode = res.modes[:, j]
            scale = float(np.max(np.abs(mode))) or 1.0
            ax.scatter(mesh.nodes[near, 1] * 1e3, mesh.nodes[near, 2] * 1e3, c=mode[near] / scale, cmap="RdBu_r",
                       vmin=-1, vmax=1, s=4, linewidths=0)
            ax.add_collection(LineCollection(seg[:, :, 1:], colors="k", linewidths=0.8))
            ax.add_collection(LineCollection(caps[MOUTH][:, :, 1:], colors="C2", linewidths=3, label="mouth, p = 0"))
            ax.add_collection(LineCollection(caps[GLOTTIS][:, :, 1:], colors="C1", linewidths=3, label="glottis"))
            ax.set_aspect("equal")
            ax.autoscale_view()
            ax.set_title(f"{label}: F{j + 1} {res.helmholtz[j]:.0f} Hz (Webster {res.webster[j]:.0f})", fontsize=8)
            ax.tick_params(labelsize=7)
            if j == 0:
                ax.set_ylabel("z (mm)", fontsize=8)
                ax.text(0.02, 0.02, f"{res.n_tets} tets", transform=ax.transAxes, fontsize=7)
            if r == len(rows) - 1:
                ax.set_xlabel("y (mm, anterior ->)", fontsize=8)
            if r == 0 and j == 0:
                ax.legend(fontsize=6, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=70)
    plt.close(fig)
