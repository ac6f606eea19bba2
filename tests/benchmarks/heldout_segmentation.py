"""The segmentation on subjects of the held-out generator (:mod:`tests.benchmarks.heldout_generator`),
with the defaults of ``workbench segment`` (the validated preset without a shape prior: there is no cohort
of the target's kind to build one from) and the simulated expert's gestures.

The sources are the project's own phantom subjects F01 and M01 (cohort seed 0); the targets come from the
other generator, in their own scanner frame. The report set (seeds from 100) was never looked at before
its figures were made; seeds 0-2 served as development data.

    python -m tests.benchmarks.heldout_segmentation --out heldout-out

writes ``results.json`` (the frozen settings and their SHA-256, one row per run, the summary with standard
errors over targets) and prints the table.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

#: the report set's first generator seed. Seeds below it are development data: the global start's shell
#: and refinement margin were chosen with subjects 0-2 (see workbench.segmentation.globalstart)
REPORT_FIRST_SEED = 100


def _target(seed: int, folder: Path) -> dict[str, Any]:
    from tests.benchmarks.heldout_generator import make_subject, write_subject

    sub = make_subject(seed)
    paths = write_subject(sub, folder / f"H{seed:02d}")
    return {"id": f"H{seed:02d}", **paths, "volume_cm3": float(sub.label.sum()) * 1e-3}


def _summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Means, SDs and standard errors over targets (a target's runs averaged first)."""
    out: dict[str, Any] = {"runs": len(rows), "targets": len({r["target"] for r in rows})}
    for key in ("before_dice", "before_mhd", "after_dice", "after_mhd", "auto_seconds"):
        per_target = [np.mean([r[key] for r in rows if r["target"] == t]) for t in sorted({r["target"] for r in rows})]
        vals = np.array([r[key] for r in rows], dtype=float)
        out[f"{key}_mean"] = float(vals.mean())
        out[f"{key}_sd"] = float(vals.std(ddof=1)) if len(vals) > 1 else 0.0
        out[f"{key}_se"] = float(np.std(per_target, ddof=1) / np.sqrt(len(per_target))) if len(per_target) > 1 else 0.0
    return out


def main(argv: list[str] | None = None) -> int:
    from workbench.imaging.phantom import load_cohort, write_cohort
    from workbench.segmentation.params import PRIOR_ONLY
    from workbench.segmentation.protocol import frozen_settings, run_one, settings_sha256

    p = argparse.ArgumentParser(prog="python -m tests.benchmarks.heldout_segmentation", description=__doc__)
    p.add_argument("--subjects", type=int, default=6, help="held-out targets [6]")
    p.add_argument("--first-seed", type=int, default=REPORT_FIRST_SEED,
                   help=f"the targets' generator seeds start here [{REPORT_FIRST_SEED}: the report set; seeds "
                        f"0-{REPORT_FIRST_SEED - 1} are development data]")
    p.add_argument("--out", required=True)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--budget", type=int, default=10, help="gestures of the simulated expert per run [10]")
    p.add_argument("--engine", default="{}", help="JSON engine overrides (the figures of record use none)")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    src_dir = out / "sources"
    if not (src_dir / "cohort.json").is_file():
        write_cohort(src_dir, 2, seed=0, workers=1)
    sources = [{"id": e.id, "image": str(e.image), "surface": str(e.surface)} for e in load_cohort(src_dir)]
    with ProcessPoolExecutor(args.workers) as ex:
        seeds = range(args.first_seed, args.first_seed + args.subjects)
        targets = list(ex.map(_target, seeds, [out / "targets"] * args.subjects))
    volumes = ", ".join(f"{t['volume_cm3']:.1f}" for t in targets)
    print(f"{len(targets)} held-out targets and {len(sources)} sources in {time.perf_counter() - t0:.0f} s; "
          f"tongue volumes {volumes} cm3", flush=True)
    engine = {**PRIOR_ONLY, **json.loads(args.engine)}
    settings = frozen_settings()
    tasks = [{"source": s, "target": t, "group": "heldout", "engine": engine, "budget": args.budget,
              "curve": False, "prealign": settings["prealign"], "cache_dir": str(out / "cache")}
             for t in targets for s in sources]
    rows = []
    with ProcessPoolExecutor(args.workers) as ex:
        for r in ex.map(run_one, tasks):
            rows.append(r)
            print(f"{r['source']} -> {r['target']}: before {r['before_dice']:.1f} % / {r['before_mhd']:.2f} mm, "
                  f"after {r['clicks']} gestures {r['after_dice']:.1f} % / {r['after_mhd']:.2f} mm; "
                  f"automatic {r['auto_seconds']:.1f} s", flush=True)
    summary = _summary(rows)
    doc = {"generator": "tests.benchmarks.heldout_generator", "command": " ".join(["python -m tests.benchmarks."
           "heldout_segmentation", *(argv if argv is not None else sys.argv[1:])]),
           "settings": {**settings, "engine_overrides": engine}, "settings_sha256": settings_sha256(settings),
           "targets": targets, "runs": rows, "summary": summary, "wall_seconds": time.perf_counter() - t0}
    (out / "results.json").write_text(json.dumps(doc, indent=1, default=str))
    s = summary
    print(f"held-out: {s['runs']} runs on {s['targets']} targets: before {s['before_dice_mean']:.1f} +- "
          f"{s['before_dice_se']:.1f} % / {s['before_mhd_mean']:.2f} +- {s['before_mhd_se']:.2f} mm; after "
          f"{s['after_dice_mean']:.1f} +- {s['after_dice_se']:.1f} % / {s['after_mhd_mean']:.2f} +- "
          f"{s['after_mhd_se']:.2f} mm (mean +- SE over targets); wrote {out / 'results.json'}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
