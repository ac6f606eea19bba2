"""``workbench bench meshing``: subject-model pipeline timings and figures, printed as medians.

Cases: a phantom subject's tongue surface (``/tmp/cohort`` when present, else generated with
:func:`workbench.imaging.phantom.generate_subject`), the boundary of the ArtiSynth generic tongue (read in
place from ``--artisynth DIR`` or ``$WORKBENCH_ARTISYNTH``) and its exactly left-right symmetric version (its left half and
that half's mirror image, :func:`workbench.meshing.symmetry.symmetric_surface`), or any surface given with
``--surface``. For each case the pipeline of :mod:`workbench.meshing.subject` runs ``--repeats`` times with
the built-in generic model; the medians of the meshing, registration and transfer times are printed with
the quality table next to the thesis' Table 3.1 and the targets (tetrahedra mean AR <= 2.45, pyramids and
wedges mean JR >= 0.84, no inverted element, mean surface gap <= 0.5 mm), the registration figures, the
transfer checks and the _L/_R table of every bundle pair (element counts, ratio; on the symmetric case the
targets: counts within 10 %, mirrored fibre paths within 1 mm). ``--json PATH`` writes the figures (and the
command) as JSON; ``--figures DIR`` writes PNG pictures of the last phantom case.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from workbench.benchdata import add_artisynth_argument, artisynth_dir
from workbench.fem.mesh import Mesh
from workbench.meshing.quality import QualityRow, nodal_jacobians
from workbench.meshing.subject import (
    FINE_ELEMENT_MM,
    SubjectModel,
    SubjectOptions,
    boundary_surface,
    build_subject_model,
    default_min_fill,
    load_generic,
)
from workbench.meshing.symmetry import PairFigures, bundle_pairs, format_pairs, symmetric_surface

#: Thesis Table 3.1 (speakers A-D): mean tetrahedron AR, mean JR of the other types (min, max over speakers).
THESIS_TABLE_3_1: dict[str, tuple[float, float]] = {
    "tet4": (2.34, 2.47), "pyr5": (0.84, 0.86), "wedge6": (0.84, 0.88), "hex8": (0.93, 0.95)}
#: Issue targets at the same element size: (measure bound, "<=" or ">="); hexahedra: none.
QUALITY_TARGETS: dict[str, tuple[float, str]] = {"tet4": (2.45, "<="), "pyr5": (0.84, ">="), "wedge6": (0.84, ">=")}
SURFACE_GAP_TARGET = 0.5  #: mm, mean distance of the mesh's boundary nodes to the surface
SYMMETRY_COUNT_TARGET = 0.10  #: |L - R| / max(L, R) on a symmetric surface
SYMMETRY_FIBRE_TARGET = 1.0  #: mm, mirrored fibre paths on a symmetric surface


def pyramid_base_jr(mesh: Mesh) -> float:
    """Mean pyramid JR with the apex left out (min / max of the four base corners' Jacobians), beside the
    quality table's JR whose apex Jacobian is the smallest of its four edge triples; nan without pyramids.

    Each apex triple spans the same tetrahedron (apex and three consecutive base corners) as one base
    corner's, so the apex's value lies within the base corners' range and the two figures agree: JR does
    not depend on how the apex is treated (smallest triple, mean of the triples, or left out)."""
    conn = mesh.cells.get("pyr5")
    if conn is None or not len(conn):
        return float("nan")
    J = nodal_jacobians(mesh.nodes, conn, "pyr5")[:, :4]
    mx = J.max(axis=1)
    return float(np.mean(np.where(mx > 0, J.min(axis=1) / np.where(mx > 0, mx, 1.0), -1.0)))


def quality_vs_thesis(rows: list[QualityRow], stats: dict[str, float],
                      mesh: Mesh | None = None) -> tuple[str, dict[str, object]]:
    """Each element type's mean quality next to the thesis' Table 3.1 and the target; text and figures.

    The pyramids' JR takes the apex's Jacobian as the smallest of its four edge triples (the thesis does
    not say how it treats the apex); with ``mesh``, the mean JR over the base corners alone is added."""
    names = {"tet4": "tetrahedra", "pyr5": "pyramids", "wedge6": "wedges", "hex8": "hexahedra"}
    lines = [f"{'element':<11} {'count':>6} {'measure':>8} {'mean':>7} {'thesis 3.1':>12} {'target':>8} {'met':>4}"]
    out: dict[str, object] = {}
    for r in rows:
        lo, hi = THESIS_TABLE_3_1[r.cell_type]
        meas = "AR" if r.cell_type == "tet4" else "JR"
        tgt = QUALITY_TARGETS.get(r.cell_type)
        met = None
        if tgt is not None:
            met = bool(r.mean <= tgt[0]) if tgt[1] == "<=" else bool(r.mean >= tgt[0])
        tgt_s = f"{tgt[1]} {tgt[0]:.2f}" if tgt else "-"
        lines.append(f"{names[r.cell_type]:<11} {r.count:>6} {meas:>8} {r.mean:>7.3f} {lo:>5.2f}-{hi:<5.2f}  "
                     f"{tgt_s:>8} {('yes' if met else 'no') if met is not None else '-':>4}")
        out[r.cell_type] = {"count": r.count, "measure": meas, "mean": r.mean, "worst": r.minimum,
                            "inverted": r.inverted, "thesis": [lo, hi], "target": list(tgt) if tgt else None,
                            "met": met}
    if mesh is not None and "pyr5" in out:
        base = pyramid_base_jr(mesh)
        lines.append(f"pyramids' mean JR with the apex left out (base corners only): {base:.3f}")
        out["pyr5"]["mean_base_corners_only"] = base  # type: ignore[index]
    inverted = int(sum(r.inverted for r in rows))
    gap = float(stats.get("mean_surface_gap", float("nan")))
    lines.append(f"inverted elements {inverted} (target 0: {'yes' if inverted == 0 else 'no'}); mean surface gap "
                 f"{gap:.3f} mm (target <= {SURFACE_GAP_TARGET} mm: {'yes' if gap <= SURFACE_GAP_TARGET else 'no'})")
    out["inverted"] = inverted
    out["mean_surface_gap_mm"] = gap
    return "\n".join(lines), out


def symmetry_figures(subject: SubjectModel, plane_x: float, symmetric: bool) -> tuple[str, list[PairFigures]]:
    """The _L/_R table of the subject's bundles (element counts; fibres in mm mirrored about x = plane_x)
    and, for a symmetric surface, the targets."""
    counts = {b.name: len(b.elements) for b in subject.model.bundles}
    fibres = {b.name: [np.asarray(f) / 1e-3 for f in b.fibres] for b in subject.muscles.bundles}
    pairs = bundle_pairs(counts, fibres, plane_x)
    text = format_pairs(pairs)
    if symmetric:
        worst_c = max(p.count_difference for p in pairs)
        worst_f = max(p.fibre_mirror_max for p in pairs)
        text += (f"\nsymmetric surface: largest count difference {100 * worst_c:.1f} % (target <= "
                 f"{100 * SYMMETRY_COUNT_TARGET:.0f} %: {'yes' if worst_c <= SYMMETRY_COUNT_TARGET else 'no'}), "
                 f"largest mirrored fibre distance {worst_f:.3f} mm (target <= {SYMMETRY_FIBRE_TARGET} mm: "
                 f"{'yes' if worst_f <= SYMMETRY_FIBRE_TARGET else 'no'})")
    return text, pairs


def _phantom_surface(cohort: Path) -> tuple[np.ndarray, np.ndarray, str]:
    from workbench.imaging.io import read_surface

    if (cohort / "cohort.json").is_file():
        from workbench.imaging.phantom import load_cohort

        entry = load_cohort(cohort)[0]
        v, f = read_surface(entry.surface)
        return v, f, f"phantom {entry.id} ({entry.surface})"
    from workbench.imaging.phantom import generate_subject

    s = generate_subject("M01", "male", 0)
    return s.tongue_vertices, s.tongue_faces, "phantom M01 (generated, seed 0)"


def _cases(args: argparse.Namespace) -> list[tuple[str, np.ndarray, np.ndarray, bool]]:
    """(label, vertices, faces, symmetric) per case."""
    out = []
    if args.surface:
        from workbench.imaging.io import read_surface

        v, f = read_surface(args.surface)
        out.append((f"surface {args.surface}", v, f, False))
        return out
    v, f, label = _phantom_surface(Path(args.cohort))
    out.append((label, v, f, False))
    folder = artisynth_dir(args.artisynth)
    if not args.no_artisynth and folder is not None and (folder / "models" / "tongue3d").is_dir():
        art = load_generic(f"artisynth:{folder}")
        av, af = boundary_surface(art.mesh)
        out.append(("ArtiSynth generic tongue surface (boundary of the 740-hex mesh)", av, af, False))
        sv, sf = symmetric_surface(av, af, 0.0, side="left", tol=1e-2)
        out.append(("ArtiSynth tongue surface made symmetric (left half and its mirror image)", sv, sf, True))
    return out


def figures(subject: SubjectModel, target: tuple[np.ndarray, np.ndarray], out_dir: Path) -> list[Path]:
    """Mid-sagittal picture of the subject mesh (bundles coloured) and of FEreg's boundary on the target."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from workbench.meshing.registration import boundary_triangles
    from workbench.meshing.subject import MM, compact_mesh
    from workbench.muscles.transfer import element_centroids

    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    mesh = subject.model.mesh.with_nodes(subject.model.mesh.nodes / MM)
    cent = element_centroids(mesh)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    left = cent[:, 0] < 0
    cmap = plt.get_cmap("tab20")
    ax = axes[0]
    ax.scatter(cent[left, 1], cent[left, 2], s=4, c="0.85")
    for i, b in enumerate(g for g in subject.model.bundles if g.side in ("L", None)):
        sel = b.elements[cent[b.elements, 0] < 2.0]
        ax.scatter(cent[sel, 1], cent[sel, 2], s=6, color=cmap(i % 20), label=b.name)
    ax.set_title("FEmesh, left half: bundles (queue rule)")
    ax.set_xlabel("y (mm, anterior)")
    ax.set_ylabel("z (mm, superior)")
    ax.set_aspect("equal")
    ax.legend(fontsize=6, ncol=2, loc="lower left", markerscale=2)
    ax = axes[1]
    tv, tf = target
    band = np.abs(tv[:, 0] - np.median(tv[:, 0])) < 1.5
    ax.scatter(tv[band, 1], tv[band, 2], s=1, c="k", label="target surface")
    reg, _, _ = compact_mesh(subject.registered)
    tris = boundary_triangles(reg)
    bn = np.unique(tris)
    bb = bn[np.abs(reg.nodes[bn, 0] - np.median(tv[:, 0])) < 3.0]
    ax.scatter(reg.nodes[bb, 1], reg.nodes[bb, 2], s=10, c="tab:red", label="FEreg boundary nodes")
    r = subject.report.registration
    ax.set_title(f"FEreg on the target: mean {r['surface_distance_mean']:.2f} mm, max {r['surface_distance_max']:.2f} mm")
    ax.set_xlabel("y (mm, anterior)")
    ax.set_aspect("equal")
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    p = out_dir / "subject_bundles_registration.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    written.append(p)
    return written


def ggp_response(subject: SubjectModel, activation: float = 0.4) -> str:
    """One line: tongue-tip displacement (mm) under GGP activation (attachments fixed), subject vs generic."""
    from workbench.anatomy.build import build_fe
    from workbench.fem import static_solve

    def tip_motion(fe: object, handles: object) -> np.ndarray:
        tip = int(handles.landmark_refs["tongue_tip"][1][0])  # type: ignore[attr-defined]
        x0 = fe.state.x[tip].copy()  # type: ignore[attr-defined]
        static_solve(fe, {"GGP": activation}, load_steps=2)  # type: ignore[arg-type]
        return (fe.state.x[tip] - x0) * 1e3  # type: ignore[attr-defined]

    lines = []
    for kind in ("fibres", "continuum"):
        d_gen = tip_motion(*build_fe(load_generic("builtin"), bones="fixed", muscles=kind))
        d_sub = tip_motion(*subject.build(muscles=kind, bones="fixed"))
        cos = float(d_gen @ d_sub / (np.linalg.norm(d_gen) * np.linalg.norm(d_sub)))
        lines.append(f"GGP {100 * activation:.0f} % ({kind}): tip moves {np.round(d_sub, 2).tolist()} mm "
                     f"(generic {np.round(d_gen, 2).tolist()} mm), direction cosine {cos:.3f}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="workbench bench meshing", description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="runs per case (default 3)")
    ap.add_argument("--size", type=float, default=5.0, help="element size, mm (default 5)")
    ap.add_argument("--iterations", type=int, default=4, help="registration iterations per lattice (default 4)")
    ap.add_argument("--cohort", default="/tmp/cohort", help="phantom cohort folder (default /tmp/cohort)")
    ap.add_argument("--surface", help="benchmark this surface (mm) instead of the phantom and ArtiSynth cases")
    add_artisynth_argument(ap)
    ap.add_argument("--no-artisynth", action="store_true", help="skip the ArtiSynth case")
    ap.add_argument("--figures", help="write PNG figures of the first case into this folder")
    ap.add_argument("--json", help="write the figures as JSON to this file")
    ap.add_argument("--min-fill", type=float, default=None,
                    help="meshing's cell removal threshold (default: from the element size, 0.5 up to "
                         f"{FINE_ELEMENT_MM:g} mm, else 0.3)")
    ap.add_argument("--no-response", action="store_true", help="skip the GGP forward simulations")
    args = ap.parse_args(argv)
    if args.min_fill is None:
        args.min_fill = default_min_fill(args.size)
    generic = load_generic("builtin")
    opts = SubjectOptions(element_size=args.size, iterations=args.iterations, min_fill=args.min_fill)
    results: list[dict[str, object]] = []
    for k, (label, v, f, symmetric) in enumerate(_cases(args)):
        times: dict[str, list[float]] = {"meshing": [], "registration": [], "transfer": [], "total": []}
        subject = None
        for _ in range(max(1, args.repeats)):
            t0 = time.perf_counter()
            subject = build_subject_model(v, f, generic, opts)
            times["total"].append(time.perf_counter() - t0)
            for key in ("meshing", "registration", "transfer"):
                times[key].append(subject.report.timings[key])
        assert subject is not None
        print(f"== {label}: {len(v)} vertices, element size {args.size} mm, {args.repeats} run(s)")
        print("median time (s): " + ", ".join(f"{key} {statistics.median(t):.2f}" for key, t in times.items()))
        m = subject.model.mesh
        print(f"FEmesh: {m.n_nodes} nodes, {m.n_elements} elements")
        print(subject.report.format())
        print()
        print("Quality next to the thesis (Table 3.1) and the targets")
        qtext, qfig = quality_vs_thesis(subject.report.quality, subject.report.mesh_stats, subject.model.mesh)
        print(qtext)
        print()
        plane = 0.5 * float(np.min(v[:, 0]) + np.max(v[:, 0]))
        print(f"Bundle pairs _L/_R (fibres mirrored about x = {plane:.2f} mm)")
        stext, pairs = symmetry_figures(subject, plane, symmetric)
        print(stext)
        if not args.no_response:
            print(ggp_response(subject))
        print()
        results.append({
            "case": label, "vertices": int(len(v)), "symmetric_surface": symmetric, "element_size_mm": args.size,
            "min_fill": args.min_fill,
            "repeats": len(times["total"]),
            "median_time_s": {key: statistics.median(t) for key, t in times.items()},
            "elements": int(m.n_elements), "nodes": int(m.n_nodes), "quality": qfig,
            "mesh_stats": subject.report.mesh_stats, "registration": subject.report.registration,
            "transfer": subject.report.transfer,
            "bundle_pairs": [{"bundle": p.name, "left": p.left, "right": p.right, "ratio": p.ratio,
                              "count_difference": p.count_difference, "fibre_mirror_max_mm": p.fibre_mirror_max,
                              "fibre_mirror_mean_mm": p.fibre_mirror_mean} for p in pairs],
        })
        if args.figures and k == 0:
            for p in figures(subject, (v, f), Path(args.figures)):
                print(f"wrote {p}")
    if args.json:
        out = Path(args.json)
        out.parent.mkdir(parents=True, exist_ok=True)
        doc = {"command": "workbench bench meshing " + " ".join(sys.argv[1:] if argv is None else list(argv)),
               "python": platform.python_version(), "machine": platform.machine(),
               "thesis_table_3_1": THESIS_TABLE_3_1, "targets": {
                   "quality": QUALITY_TARGETS, "mean_surface_gap_mm": SURFACE_GAP_TARGET,
                   "symmetric_count_difference": SYMMETRY_COUNT_TARGET, "symmetric_fibre_mm": SYMMETRY_FIBRE_TARGET},
               "cases": results}
        out.write_text(json.dumps(doc, indent=1, default=float))
        print(f"wrote {out}")
    return 0
