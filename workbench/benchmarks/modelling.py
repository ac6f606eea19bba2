"""``workbench bench modelling``: fibre edits (membership update time) and symmetric transfer, as medians.

Case *edits*: a fine mesh of the built-in generic tongue's own boundary (meshed at ``--size`` mm, about
the element count of a 5 mm subject model) carrying the generic model's fibres, radii fitted on the
generic mesh. Each edit moves one control point of a fibre (GGP_L, and TRANS_L, the bundle with the most
fibres) and times, median of ``--repeats``: the recorded command with its incremental membership update,
the drag preview (the same update, nothing recorded) and, for the ratio, a membership computed whole.
Goal: one fibre's membership within 200 ms.

Case *symmetry*: the browser's build path (:func:`workbench.modelling.build_model`, the subject pipeline)
on an exactly left-right symmetric surface (the generic tongue's boundary under a warp even in x, its left
half mirrored), then the _L/_R element counts of the editable model's membership (what the Model tab
shows) and the mirrored fibre paths of every pair. Targets: counts within 10 %, paths within 1 mm.
``--json PATH`` writes the figures with the command.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

MEMBERSHIP_GOAL_S = 0.200
COUNT_TARGET = 0.10
FIBRE_TARGET_MM = 1.0


def _median_time(fn: Callable[[], Any], repeats: int) -> float:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return statistics.median(out)


def _time_bundle(ed: Any, name: str, repeats: int, rng: np.random.Generator) -> dict[str, Any]:
    """Median times of moving the middle control point of fibre 0 of ``name`` (recorded, preview, whole)."""
    from workbench.muscles.fibres import membership, with_fibres

    b = ed.muscles.bundle(name)
    fib = b.fibres[0]
    j = len(fib) // 2

    def record() -> None:
        p = fib[j] + rng.normal(0.0, 1.5, 3)
        ed.apply("move_point", bundle=name, index=0, point=j, position=p.tolist())

    t_cmd = _median_time(record, repeats)
    field = ed.membership.field
    assert field is not None

    def preview() -> None:
        g = fib.copy()
        g[j] = fib[j] + rng.normal(0.0, 1.5, 3)
        fibres = list(ed.muscles.bundle(name).fibres)
        fibres[0] = g
        field.updated(ed.muscles.with_bundle(with_fibres(ed.muscles.bundle(name), fibres)), [name]).result()

    t_prev = _median_time(preview, repeats)
    t_full = _median_time(lambda: membership(ed.mesh, ed.muscles), max(1, repeats // 3))
    segs = sum(len(x) - 1 for x in b.fibres)
    return {"fibres": len(b.fibres), "segments": segs, "command_s": t_cmd, "preview_s": t_prev,
            "whole_membership_s": t_full, "speedup": t_full / t_cmd}


def edits_case(size: float, repeats: int) -> dict[str, Any]:
    from workbench.meshing.mixed import mesh_surface
    from workbench.meshing.subject import boundary_surface, load_generic
    from workbench.modelling import from_tongue_model
    from workbench.muscles.editing import FibreEditor

    generic = load_generic("builtin")
    v, f = boundary_surface(generic.mesh)
    t0 = time.perf_counter()
    mesh = mesh_surface(v, f, size).mesh
    t_mesh = time.perf_counter() - t0
    muscles = from_tongue_model(generic).muscles
    ed = FibreEditor(mesh, muscles)
    t0 = time.perf_counter()
    _ = ed.membership
    t_first = time.perf_counter() - t0
    out: dict[str, Any] = {"mesh_elements": mesh.n_elements, "mesh_nodes": mesh.n_nodes, "element_size_mm": size,
                           "meshing_s": t_mesh, "first_membership_s": t_first, "bundles": {}}
    rng = np.random.default_rng(0)
    for name in ("GGP_L", "TRANS_L"):
        out["bundles"][name] = _time_bundle(ed, name, repeats, rng)
    return out


def symmetry_case(size: float, iterations: int) -> dict[str, Any]:
    from workbench.meshing.subject import boundary_surface, load_generic
    from workbench.meshing.symmetry import bundle_pairs, symmetric_surface
    from workbench.modelling import build_model

    v, f = boundary_surface(load_generic("builtin").mesh)
    x, y, z = v.T
    w = np.stack([1.06 * x, 0.93 * y + 2.5 * np.sin(z / 14.0), 1.04 * z + 2.0 * np.cos(y / 18.0)], axis=1)
    plane = 1.5
    sv, sf = symmetric_surface(w + [plane, 4.0, -3.0], f, plane, tol=1e-6)
    t0 = time.perf_counter()
    model = build_model(sv, sf, size, subject_options={"iterations": iterations})
    t_build = time.perf_counter() - t0
    counts = model.membership_counts()
    fibres = {b.name: list(b.fibres) for b in model.muscles.bundles}
    pairs = bundle_pairs(counts, fibres, plane)
    rows = {p.name: {"left": p.left, "right": p.right, "ratio": p.ratio, "count_difference": p.count_difference,
                     "fibre_mirror_max_mm": p.fibre_mirror_max, "fibre_mirror_mean_mm": p.fibre_mirror_mean}
            for p in pairs}
    return {"vertices": len(sv), "element_size_mm": size, "build_s": t_build, "plane_x_mm": plane,
            "model_plane_x_mm": model.mid_x, "elements": model.mesh.n_elements, "pairs": rows,
            "worst_count_difference": max(p.count_difference for p in pairs),
            "worst_fibre_mirror_mm": max(p.fibre_mirror_max for p in pairs)}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="workbench bench modelling", description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15, help="timed edits per bundle (default 15)")
    ap.add_argument("--size", type=float, default=4.0,
                    help="element size of the edits case's mesh, mm (default 4)")
    ap.add_argument("--symmetry-size", type=float, default=5.0, help="element size of the symmetry case, mm")
    ap.add_argument("--iterations", type=int, default=2, help="registration iterations per lattice (symmetry)")
    ap.add_argument("--no-symmetry", action="store_true", help="skip the symmetric-transfer case")
    ap.add_argument("--json", help="write the figures as JSON to this file")
    args = ap.parse_args(argv)
    doc: dict[str, Any] = {"command": "workbench bench modelling " + " ".join(argv or sys.argv[1:]),
                           "machine": platform.platform(), "python": platform.python_version()}
    e = edits_case(args.size, max(1, args.repeats))
    doc["edits"] = e
    print(f"== fibre edits: generic tongue meshed at {args.size} mm: {e['mesh_elements']} elements, "
          f"{e['mesh_nodes']} nodes; first membership {e['first_membership_s']:.3f} s")
    print(f"{'bundle':<8} {'fibres':>6} {'segs':>5} {'command':>9} {'preview':>9} {'whole':>9} {'ratio':>6} "
          f"{'goal':>7} {'met':>4}")
    for name, r in e["bundles"].items():
        met = "yes" if r["command_s"] <= MEMBERSHIP_GOAL_S else "no"
        print(f"{name:<8} {r['fibres']:>6} {r['segments']:>5} {1e3 * r['command_s']:>7.1f}ms "
              f"{1e3 * r['preview_s']:>7.1f}ms {1e3 * r['whole_membership_s']:>7.1f}ms {r['speedup']:>6.1f} "
              f"{1e3 * MEMBERSHIP_GOAL_S:>5.0f}ms {met:>4}")
    print(f"(medians of {args.repeats}; 'command' = one recorded move_point with its membership update, "
          "'whole' = membership recomputed from scratch)")
    if not args.no_symmetry:
        s = symmetry_case(args.symmetry_size, args.iterations)
        doc["symmetry"] = s
        print(f"\n== symmetric transfer (browser build path): {s['vertices']} vertices, {s['elements']} elements "
              f"at {args.symmetry_size} mm, built in {s['build_s']:.1f} s; plane x = {s['plane_x_mm']} mm "
              f"(model's {s['model_plane_x_mm']:.3f} mm)")
        print(f"{'bundle':<7} {'_L':>5} {'_R':>5} {'L/R':>6} {'|L-R|/max':>9} {'fibre mirror max':>17}")
        for name, r in s["pairs"].items():
            print(f"{name:<7} {r['left']:>5} {r['right']:>5} {r['ratio']:>6.3f} {100 * r['count_difference']:>8.1f}% "
                  f"{r['fibre_mirror_max_mm']:>14.4f} mm")
        ok_c = s["worst_count_difference"] <= COUNT_TARGET
        ok_f = s["worst_fibre_mirror_mm"] <= FIBRE_TARGET_MM
        print(f"largest count difference {100 * s['worst_count_difference']:.1f} % (target <= "
              f"{100 * COUNT_TARGET:.0f} %: {'yes' if ok_c else 'no'}); largest mirrored fibre distance "
              f"{s['worst_fibre_mirror_mm']:.4f} mm (target <= {FIBRE_TARGET_MM} mm: {'yes' if ok_f else 'no'})")
    if args.json:
        p = Path(args.json)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(doc, indent=1))
        print(f"figures: {p}")
    return 0
