# ruff: noqa: T201
"""``workbench bench phantom``: timing of subject and cohort generation, and the atlas-registration baseline.

Prints the median time of generating one subject (default grid 160 x 160 x 138 at 0.94 mm), the wall time
of a whole cohort with a process pool, the ground-truth checks (watertight surface, Dice between the
rasterised surface and the label map) and the Dice a plain intensity-based atlas registration reaches
between pairs of subjects of the same group.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path


def _cpu_seconds() -> float:
    import resource

    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="workbench bench phantom", description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=18, help="cohort size (default 18)")
    ap.add_argument("--workers", type=int, default=None, help="processes for the cohort (default: CPU count)")
    ap.add_argument("--repeats", type=int, default=3, help="repeats of the single-subject timing")
    ap.add_argument("--out", default=None, help="cohort folder (default: a temporary folder, removed)")
    ap.add_argument("--atlas-pairs", type=int, default=4, help="registration pairs (0 = skip)")
    ap.add_argument("--atlas-spacing", type=float, default=1.88, help="grid of the registration check (mm)")
    ap.add_argument("--skip-cohort", action="store_true")
    args = ap.parse_args(list(argv or []))

    from workbench.geometry import rasterize_surface
    from workbench.imaging.phantom import generate_subject, load_cohort, write_cohort
    from workbench.imaging.phantom.atlas import register_labels
    from workbench.imaging.phantom.cohort import subject_ids, subject_seed
    from workbench.imaging.phantom.surface import is_closed_outward
    from workbench.imaging.volume import dice

    times = []
    subject = None
    cpu_times = []
    for r in range(max(1, args.repeats)):
        t0 = time.perf_counter()
        c0 = time.process_time()
        subject = generate_subject("M01", "male", subject_seed(0, "M01") + r)
        times.append(time.perf_counter() - t0)
        cpu_times.append(time.process_time() - c0)
    assert subject is not None
    lab = subject.labels
    d = dice(rasterize_surface(subject.tongue_vertices, subject.tongue_faces, lab.affine, lab.shape), lab.data)
    print(f"single subject ({'x'.join(map(str, lab.shape))} voxels of {lab.spacing[0]:.2f} mm): "
          f"median {statistics.median(times):.2f} s wall, {statistics.median(cpu_times):.2f} s CPU over "
          f"{len(times)} runs")
    print(f"  surface: {len(subject.tongue_faces)} triangles, watertight and outward: "
          f"{is_closed_outward(subject.tongue_vertices, subject.tongue_faces)}; Dice(rasterised surface, labels) "
          f"= {100 * d:.3f} %")

    if not args.skip_cohort:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(args.out) if args.out else Path(tmp) / "cohort"
            t0 = time.perf_counter()
            cpu0 = _cpu_seconds()
            write_cohort(out, args.subjects, seed=0, workers=args.workers)
            wall = time.perf_counter() - t0
            cpu = _cpu_seconds() - cpu0
            n = len(load_cohort(out))
            print(f"cohort of {n} subjects: {wall:.1f} s wall ({wall / n:.2f} s per subject), goal < 120 s; "
                  f"CPU {cpu:.1f} s in all processes ({cpu / n:.2f} s per subject, {cpu / 2:.1f} s on 2 idle cores)")

    if args.atlas_pairs > 0:
        ids = [sid for sid, g in subject_ids(max(args.subjects, 4)) if g == "male"][: args.atlas_pairs + 1]
        subs = {sid: generate_subject(sid, "male", subject_seed(0, sid), spacing=args.atlas_spacing) for sid in ids}
        scores, aff, ident = [], [], []
        for a, b in zip(ids[:-1], ids[1:]):
            t0 = time.perf_counter()
            res = register_labels(subs[a].image, subs[a].labels, subs[b].image, subs[b].labels)
            scores.append(res.dice)
            aff.append(res.affine_dice)
            ident.append(res.identity_dice)
            print(f"atlas {a} -> {b}: Dice {100 * res.dice:.1f} % (affine only {100 * res.affine_dice:.1f} %, "
                  f"no registration {100 * res.identity_dice:.1f} %) in {time.perf_counter() - t0:.0f} s")
        print(f"atlas baseline (affine + B-spline, Mattes MI, {args.atlas_spacing} mm grid): median Dice "
              f"{100 * statistics.median(scores):.1f} % over {len(scores)} pairs; thesis' interactive method: 90.4 %")
    return 0
