"""Sub-command ``workbench cine track CINE_DIR --out DIR``: the tongue tracked through a cine phantom's
frames, displacement fields estimated, both scored against the truth (:mod:`workbench.tracking.run`)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from workbench.errors import InputError


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("cine", help="cine series: track the tongue through the frames (propagated "
                              "segmentation and displacement fields)")
    sub = p.add_subparsers(dest="cine_command", metavar="CINE_COMMAND", required=True)
    t = sub.add_parser("track", help="segment frame 0, propagate through the frames, estimate the displacement "
                       "fields and score both against the cine phantom's truth")
    t.add_argument("cine_dir", help="a cine folder (workbench phantom cine --out CINE_DIR)")
    t.add_argument("--out", required=True, help="output folder (written whole or not at all)")
    t.add_argument("--frames", type=int, default=None, help="track only the first N frames [all]")
    t.add_argument("--gestures", type=int, default=10,
                   help="the simulated expert's drags on frame 0 [10]; later frames get none")
    t.add_argument("--expert", default=None, metavar="JSON",
                   help='more simulated-expert budgets per frame, e.g. \'{"12": 3}\'')
    t.add_argument("--seed", type=int, default=0, help="seed of the frame-0 source (its deformation and noise)")
    t.add_argument("--no-tags", action="store_true",
                   help="estimate the fields from the tracked surfaces only, even when the cine has tagged stacks")
    t.add_argument("--force", action="store_true", help="replace --out even when it holds other files")
    t.set_defaults(func=_cmd_track)


def _budgets(text: str | None) -> dict[int, int]:
    if not text:
        return {}
    try:
        raw = json.loads(text)
        return {int(k): int(v) for k, v in dict(raw).items()}
    except (ValueError, TypeError) as exc:
        raise InputError(f"--expert must be a JSON object frame -> drags: {exc}", "--expert") from None


def _cmd_track(args: argparse.Namespace) -> int:
    from workbench.progress import ProgressBar
    from workbench.tracking.run import format_table, track_cine

    bar = ProgressBar()
    cmd = "workbench " + " ".join(sys.argv[1:]) if sys.argv else "workbench cine track"
    result = track_cine(args.cine_dir, args.out, frames=args.frames, frame0_budget=args.gestures,
                        expert_budget=_budgets(args.expert), seed=args.seed, force=args.force, tags=not args.no_tags,
                        progress=lambda f, what: bar(f, what), command=cmd)
    bar.done()
    print(format_table(result))
    print(f"wrote {args.out}/tracking.json, displacement.npz and surfaces/ ({result['seconds']['total']:.0f} s)")
    return 0
