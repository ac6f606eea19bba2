"""The same activation before and after fibre edits: two static equilibria on one mesh and their difference.

:func:`compare` solves the model's FE problem (:meth:`EditableModel.deform`, from rest) once with each
of two muscle sets and reports, in mm: the per-node distance between the two deformed meshes, its
maximum and mean over the boundary (surface) nodes, the displacement of the tongue tip (the most
anterior boundary node at rest, largest y) and of the dorsum (the highest, largest z) under each, and per
bundle the element counts before and after and the elements that joined or left it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from workbench.modelling.editable import EditableModel
from workbench.muscles.fibres import MuscleSet
from workbench.types import FloatArray, IntArray, StrPath


@dataclass(frozen=True)
class BundleChange:
    """Element membership of one bundle before and after: counts and elements joined / left."""

    name: str
    before: int
    after: int
    joined: int
    left: int


@dataclass(frozen=True)
class Comparison:
    """Two deformed states of one mesh (mm) under the same activations.

    Attributes
    ----------
    activations: ``{muscle or group: activation}`` as given.
    rest: (n, 3) node positions at rest; before, after: (n, 3) equilibria with the two muscle sets.
    boundary: (t, 3) boundary triangles. difference: (n,) |after - before| per node.
    tip, dorsum: node indices of the landmarks (see the module docstring).
    bundles: per-bundle :class:`BundleChange`, in the model's order.
    """

    activations: dict[str, float]
    rest: FloatArray
    before: FloatArray
    after: FloatArray
    boundary: IntArray
    difference: FloatArray
    tip: int
    dorsum: int
    bundles: tuple[BundleChange, ...]

    @property
    def surface_nodes(self) -> IntArray:
        return np.unique(self.boundary)

    def figures(self) -> dict[str, Any]:
        """The figures as plain numbers (mm), for JSON."""
        s = self.surface_nodes
        d = self.difference[s]

        def disp(x: FloatArray, i: int) -> list[float]:
            return [float(v) for v in x[i] - self.rest[i]]

        return {
            "activations": dict(self.activations),
            "surface_difference_max_mm": float(d.max()),
            "surface_difference_mean_mm": float(d.mean()),
            "max_displacement_before_mm": float(np.linalg.norm(self.before - self.rest, axis=1).max()),
            "max_displacement_after_mm": float(np.linalg.norm(self.after - self.rest, axis=1).max()),
            "tip_node": int(self.tip),
            "tip_displacement_before_mm": disp(self.before, self.tip),
            "tip_displacement_after_mm": disp(self.after, self.tip),
            "dorsum_node": int(self.dorsum),
            "dorsum_displacement_before_mm": disp(self.before, self.dorsum),
            "dorsum_displacement_after_mm": disp(self.after, self.dorsum),
            "bundles": {b.name: {"before": b.before, "after": b.after, "joined": b.joined, "left": b.left}
                        for b in self.bundles},
        }

    def format(self) -> str:
        """Human-readable summary (mm)."""
        f = self.figures()

        def vec(v: list[float]) -> str:
            return "(" + ", ".join(f"{x:+.2f}" for x in v) + f") |{np.linalg.norm(v):.2f}|"

        acts = ", ".join(f"{k}={v:g}" for k, v in self.activations.items())
        lines = [
            f"activation {acts}: surface difference max {f['surface_difference_max_mm']:.3f} mm, "
            f"mean {f['surface_difference_mean_mm']:.3f} mm",
            f"max displacement: before {f['max_displacement_before_mm']:.2f} mm, "
            f"after {f['max_displacement_after_mm']:.2f} mm",
            f"tip (node {self.tip}) moved: before {vec(f['tip_displacement_before_mm'])}, "
            f"after {vec(f['tip_displacement_after_mm'])} mm",
            f"dorsum (node {self.dorsum}) moved: before {vec(f['dorsum_displacement_before_mm'])}, "
            f"after {vec(f['dorsum_displacement_after_mm'])} mm",
            f"{'bundle':<9} {'before':>6} {'after':>6} {'joined':>6} {'left':>5}",
        ]
        for b in self.bundles:
            mark = "" if (b.joined or b.left) else "  (unchanged)"
            lines.append(f"{b.name:<9} {b.before:>6} {b.after:>6} {b.joined:>6} {b.left:>5}{mark}")
        return "\n".join(lines)

    def write(self, out: StrPath) -> dict[str, Path]:
        """Write ``before.ply`` and ``after.ply`` (the deformed boundary surfaces, mm) and ``compare.json``."""
        from workbench.imaging.io import write_surface

        d = Path(out)
        d.mkdir(parents=True, exist_ok=True)
        s = self.surface_nodes
        local = np.full(len(self.rest), -1, dtype=np.int64)
        local[s] = np.arange(len(s))
        faces = local[self.boundary]
        files = {"before": write_surface(self.before[s], faces, d / "before.ply"),
                 "after": write_surface(self.after[s], faces, d / "after.ply")}
        doc = {**self.figures(), "difference_per_surface_node_mm": self.difference[s].tolist(),
               "units": "mm, RAS+", "surfaces": {k: p.name for k, p in files.items()}}
        (d / "compare.json").write_text(json.dumps(doc, indent=1))
        files["json"] = d / "compare.json"
        return files


def plot_comparison(res: Comparison, path: StrPath, title: str = "") -> Path:
    """PNG of the two deformed surfaces overlaid: seen from the left (y, z) and from above (x, y).

    The unedited equilibrium is drawn as a blue wireframe, the edited one's surface nodes coloured by
    the per-node difference (mm); tip and dorsum marked.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    s = res.surface_nodes
    edges = np.unique(np.sort(np.concatenate([res.boundary[:, [0, 1]], res.boundary[:, [1, 2]],
                                              res.boundary[:, [2, 0]]]), axis=1), axis=0)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8), constrained_layout=True)
    top = float(res.difference[s].max()) or 1.0
    sc = None
    for ax, (i, j, label) in zip(axes, ((1, 2, "from the left: y anterior, z up"), (0, 1, "from above: x right, y anterior"))):
        ax.add_collection(LineCollection(res.before[edges][:, :, [i, j]], colors=(0.16, 0.16, 0.63, 0.35),
                                         linewidths=0.4, label="unedited fibres"))
        order = np.argsort(res.difference[s])
        sc = ax.scatter(res.after[s[order], i], res.after[s[order], j], c=res.difference[s[order]], s=6,
                        cmap="Reds", vmin=0.0, vmax=top, label="edited fibres")
        for node, mark in ((res.tip, "tip"), (res.dorsum, "dorsum")):
            ax.plot(*res.after[node, [i, j]], "k^", ms=6)
            ax.annotate(mark, res.after[node, [i, j]], textcoords="offset points", xytext=(4, 4), fontsize=8)
        ax.set_aspect("equal")
        ax.autoscale()
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("mm")
    assert sc is not None
    fig.colorbar(sc, ax=axes, label="difference, mm", shrink=0.8)
    axes[0].legend(loc="lower left", fontsize=8)
    acts = ", ".join(f"{k}={v:g}" for k, v in res.activations.items())
    f = res.figures()
    fig.suptitle(title or f"{acts}: surface difference max {f['surface_difference_max_mm']:.2f} mm, "
                 f"mean {f['surface_difference_mean_mm']:.2f} mm", fontsize=10)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    from PIL import Image

    with Image.open(out) as im:  # a palette image: a tenth of the size, the same picture to the eye
        small = im.convert("RGB").quantize(colors=128)
    small.save(out, optimize=True)
    return out


def landmark_nodes(rest: FloatArray, boundary: IntArray) -> tuple[int, int]:
    """(tip, dorsum): the boundary nodes of largest y (anterior) and largest z (up) at rest."""
    s = np.unique(boundary)
    return int(s[np.argmax(rest[s, 1])]), int(s[np.argmax(rest[s, 2])])


def compare(model: EditableModel, before: MuscleSet, after: MuscleSet, activations: dict[str, float],
            load_steps: int = 2) -> Comparison:
    """Static equilibria of ``model``'s mesh with ``before`` and with ``after`` under ``activations``."""
    a = model.with_muscles(before)
    b = model.with_muscles(after)
    a.activations(activations)  # checked before any solve
    xa = a.deform(activations, load_steps)
    xb = b.deform(activations, load_steps)
    rest = model.mesh.nodes
    ca, cb = a.editor.membership.elements, b.editor.membership.elements
    changes = []
    for name in model.bundle_names:
        ea, eb = set(ca[name].tolist()), set(cb[name].tolist())
        changes.append(BundleChange(name, len(ea), len(eb), len(eb - ea), len(ea - eb)))
    tip, dorsum = landmark_nodes(rest, model.boundary)
    return Comparison(dict(activations), rest.copy(), xa, xb, model.boundary,
                      np.linalg.norm(xb - xa, axis=1), tip, dorsum, tuple(changes))


def compare_edits(model: EditableModel, activations: dict[str, float], load_steps: int = 2) -> Comparison:
    """:func:`compare` of the editor's starting muscle set with its current one."""
    return compare(model, model.editor.initial_muscles, model.editor.muscles, activations, load_steps)
