"""``workbench bench meshing``: subject-model pipeline timings and figures, printed as medians.

Cases: a phantom subject's tongue surface (``/tmp/cohort`` when present, else generated with
:func:`workbench.imaging.phantom.generate_subject`) and the boundary of the ArtiSynth generic tongue (read in
place from ``../shared/data/artisynth``), or any surface given with ``--surface``. For each case the pipeline
of :mod:`workbench.meshing.subject` runs ``--repeats`` times with the built-in generic model; the medians of
the meshing, registration and transfer times are printed with the quality table, the registration figures
and the transfer checks of the last run. ``--figures DIR`` writes PNG pictures of the last phantom case.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from workbench.meshing.subject import (
    SubjectModel,
    SubjectOptions,
    boundary_surface,
    build_subject_model,
    load_generic,
)

ARTISYNTH = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "artisynth"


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


def _cases(args: argparse.Namespace) -> list[tuple[str, np.ndarray, np.ndarray]]:
    out = []
    if args.surface:
        from workbench.imaging.io import read_surface

        v, f = read_surface(args.surface)
        out.append((f"surface {args.surface}", v, f))
        return out
    v, f, label = _phantom_surface(Path(args.cohort))
    out.append((label, v, f))
    if not args.no_artisynth and (ARTISYNTH / "models" / "tongue3d").is_dir():
        art = load_generic(f"artisynth:{ARTISYNTH}")
        av, af = boundary_surface(art.mesh)
        out.append(("ArtiSynth generic tongue surface (boundary of the 740-hex mesh)", av, af))
    return out


def figures(subject: SubjectModel, target: tuple[np.ndarray, np.ndarray], out_dir: Path) -> list[Path]:
    """Mid-sagittal picture of the subject mesh (bundles coloured) and of FEreg's boundary on the target."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from workbench.meshing.registration import boundary_triangles
    from workbench.meshing.subject import MM, _compact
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
    reg, _, _ = _compact(subject.registered)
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
    ap.add_argument("--no-artisynth", action="store_true", help="skip the ArtiSynth case")
    ap.add_argument("--figures", help="write PNG figures of the first case into this folder")
    args = ap.parse_args(argv)
    generic = load_generic("builtin")
    opts = SubjectOptions(element_size=args.size, iterations=args.iterations)
    for k, (label, v, f) in enumerate(_cases(args)):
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
        print(ggp_response(subject))
        print()
        if args.figures and k == 0:
            for p in figures(subject, (v, f), Path(args.figures)):
                print(f"wrote {p}")
    return 0
