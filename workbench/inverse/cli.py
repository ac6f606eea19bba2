"""``workbench inverse ...``: inverse simulation from tracked tissue motion."""

from __future__ import annotations

import argparse
from pathlib import Path


def _cmd_synthetic(args: argparse.Namespace) -> int:
    from workbench.inverse.demo import run_demo

    return run_demo(args)


def _cmd_sweep(args: argparse.Namespace) -> int:
    from workbench.inverse.run import run_synthetic, smoothness

    print(f"{'alpha':>8} {'beta':>8} {'track mm':>9} {'RMSE':>7} {'smooth 1/s':>10}")
    for a in args.alphas:
        for b in args.betas:
            r = run_synthetic(alpha=a, beta=b, seed=args.seed)
            print(f"{a:>8.0e} {b:>8.0e} {r.tracking_mean:>9.3f} {r.activation_rmse:>7.4f} "
                  f"{smoothness(r.result.activations, r.settings['h']):>10.3f}", flush=True)
    return 0


def _cmd_track(args: argparse.Namespace) -> int:
    import numpy as np

    from workbench.anatomy.build import build_fe
    from workbench.anatomy.generic import default_model
    from workbench.anatomy.model import load as load_model
    from workbench.inverse.motion import read_series, read_trajectories_csv
    from workbench.inverse.report import (
        plot_activations,
        tracking_table,
        write_activations_csv,
        write_errors_csv,
    )
    from workbench.inverse.run import TONGUE_EXCITERS
    from workbench.inverse.synthetic import default_markers
    from workbench.inverse.tracking import TrackingController
    from workbench.units import MM

    model = default_model() if args.model == "builtin" else load_model(args.model)
    fe, _ = build_fe(model, bones="fixed")
    nodes_mm = fe.state.x / MM
    free = ~fe._fixed.any(axis=1)
    markers = default_markers(nodes_mm, np.flatnonzero((nodes_mm[:, 0] < -1.0) & free), args.markers)
    for i in markers:
        fe.add_marker(fe.state.x[i])
    if args.motion.endswith(".csv"):
        targets = read_trajectories_csv(args.motion, frame_interval=args.frame_interval)
    else:
        series = read_series(args.motion, frame_interval=args.frame_interval)
        series.check(n_frames=args.frames)
        targets = series.trajectories(nodes_mm[markers], radius=args.radius)
    controls = args.controls.split(",") if args.controls else list(TONGUE_EXCITERS)
    ctl = TrackingController(fe, targets, controls, alpha=args.alpha, beta=args.beta, h=args.h,
                             symmetric=args.symmetric)
    from workbench.progress import ProgressBar

    bar = ProgressBar()
    res = ctl.run(progress=lambda f: bar(f, "inverse simulation"))
    bar.done()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(tracking_table({Path(args.motion).name: res.summary(targets.times)}))
    write_activations_csv(res, out / "activations.csv")
    write_errors_csv(res, targets.times, out / "tracking_errors.csv")
    plot_activations(res, out / "activations.png")
    print(f"flagged steps: {len(res.flagged_steps)}; wrote {out}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("inverse", help="muscle activations from tracked tissue motion")
    isub = p.add_subparsers(dest="inverse_command", metavar="ACTION", required=True)
    q = isub.add_parser("synthetic", help="the built-in ground-truth case (same as `workbench demo inverse`)")
    q.add_argument("--out", default="inverse-demo")
    q.add_argument("--alpha", type=float, default=1e-3)
    q.add_argument("--beta", type=float, default=1e-3)
    q.add_argument("--seed", type=int, default=0)
    q.set_defaults(func=_cmd_synthetic)
    q = isub.add_parser("sweep", help="trade-off of alpha and beta on the synthetic case")
    q.add_argument("--alphas", type=float, nargs="+", default=[1e-4, 1e-3, 1e-2])
    q.add_argument("--betas", type=float, nargs="+", default=[1e-4, 1e-2])
    q.add_argument("--seed", type=int, default=0)
    q.set_defaults(func=_cmd_sweep)
    q = isub.add_parser("track", help="estimate activations from displacement fields (.npz, .nii.gz) or CSV paths")
    q.add_argument("motion", help="displacement fields relative to frame 1, or point trajectories (CSV, mm)")
    q.add_argument("--model", default="builtin", help="'builtin' or a model folder (workbench import artisynth)")
    q.add_argument("--out", default="inverse-out")
    q.add_argument("--frames", type=int, default=None, help="expected number of frames (checked)")
    q.add_argument("--frame-interval", type=float, default=None, help="s between frames (if not in the file)")
    q.add_argument("--markers", type=int, default=32)
    q.add_argument("--radius", type=float, default=2.0, help="sphere-averaging radius, mm")
    q.add_argument("--controls", default="", help="comma-separated exciters (default: the 11 bilateral groups)")
    q.add_argument("--symmetric", action="store_true", help="left and right controls share an activation")
    q.add_argument("--alpha", type=float, default=1e-3)
    q.add_argument("--beta", type=float, default=1e-3)
    q.add_argument("--h", type=float, default=0.01)
    q.set_defaults(func=_cmd_track)
