"""Sub-command ``workbench pipeline CINE_DIR --out DIR``: every stage on a cine series, one report
(:mod:`workbench.pipeline.run`)."""

from __future__ import annotations

import argparse
import sys
from typing import Any


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("pipeline", help="a cine series end to end: tracking, subject model, inverse, "
                              "acoustics, and one report against the truth")
    p.add_argument("cine_dir", help="a cine folder (workbench phantom cine --out CINE_DIR)")
    p.add_argument("--out", required=True, help="output folder (report.html, results.json, the stages' files)")
    p.add_argument("--frames", type=int, default=None, help="only the first N frames [all]")
    p.add_argument("--gestures", type=int, default=10, help="the simulated expert's drags on frame 0 [10]")
    p.add_argument("--element-size", type=float, default=8.0, help="the subject model's element size, mm [8]")
    p.add_argument("--markers", type=int, default=32, help="markers inside the tongue [32]")
    p.add_argument("--no-acoustics", action="store_true", help="skip the airway and audio stage")
    p.add_argument("--seed", type=int, default=0, help="seed of the frame-0 source")
    p.add_argument("--reuse-tracking", action="store_true",
                   help="keep OUT/tracking when it holds a tracking run with the same frames, gestures and seed")
    p.add_argument("--force", action="store_true", help="write into --out even when it holds other files")
    p.set_defaults(func=_cmd_pipeline)


def _cmd_pipeline(args: argparse.Namespace) -> int:
    from workbench.pipeline.report import format_summary
    from workbench.pipeline.run import PipelineOptions, run_pipeline
    from workbench.progress import ProgressBar

    cmd = "workbench " + " ".join(sys.argv[1:]) if sys.argv else "workbench pipeline"
    opts = PipelineOptions(frames=args.frames, gestures=args.gestures, element_size=args.element_size,
                           n_markers=args.markers, acoustics=not args.no_acoustics, seed=args.seed, command=cmd,
                           reuse_tracking=args.reuse_tracking)
    bar = ProgressBar()
    res = run_pipeline(args.cine_dir, args.out, opts, force=args.force, progress=bar,
                       log=lambda m: print(m, file=sys.stderr))
    bar.done()
    print(format_summary(res))
    print(f"wrote {args.out}/report.html and results.json ({res['seconds']['total']:.0f} s)")
    return 0
