"""``workbench demo inverse``: the built-in ground-truth case, end to end, with its figures."""

from __future__ import annotations

import argparse
from pathlib import Path


def run_demo(args: argparse.Namespace) -> int:
    from workbench.inverse.report import (
        plot_activations,
        tracking_table,
        write_activations_csv,
        write_errors_csv,
    )
    from workbench.inverse.run import run_synthetic, smoothness
    from workbench.inverse.synthetic import SOUND_FRAMES

    out = Path(getattr(args, "out", None) or "inverse-demo")
    out.mkdir(parents=True, exist_ok=True)
    alpha = float(getattr(args, "alpha", 1e-3) or 1e-3)
    beta = float(getattr(args, "beta", 1e-3) or 1e-3)
    from workbench.progress import ProgressBar

    bar = ProgressBar()
    rep = run_synthetic(alpha=alpha, beta=beta, seed=int(getattr(args, "seed", 0) or 0), progress=bar)
    bar.done()
    res = rep.result
    print("synthetic /@-gis/-like case on the built-in generic model: 26 frames, 36 ms, 32 markers (left half), "
          f"noise {rep.settings['noise_mm']} mm")
    print(f"forward simulation {rep.seconds_forward:.1f} s, inverse {rep.seconds_inverse:.1f} s "
          f"({len(res.times) - 1} steps of {rep.settings['h'] * 1000:.0f} ms)")
    print(tracking_table({"tracking vs measured (mm)": (rep.tracking_mean, rep.tracking_sd)}))
    print(f"markers vs noise-free truth: {rep.truth_error_mean:.3f} mm")
    print(f"activation RMSE vs the true pattern: {rep.activation_rmse:.4f}   smoothness "
          f"{smoothness(res.activations, rep.settings['h']):.3f} 1/s   flagged steps: {len(res.flagged_steps)}")
    for c, v in rep.per_control_rmse.items():
        print(f"  {c:<6} RMSE {v:.4f}  peak {res.activations[:, res.controls.index(c)].max():.3f}")
    write_activations_csv(res, out / "activations.csv")
    write_errors_csv(res, rep.case.frame_times, out / "tracking_errors.csv")
    plot_activations(res, out / "activations.png", rep.case.true_activations, rep.case.step_times,
                     sounds={k: v for k, v in SOUND_FRAMES.items()},
                     title="synthetic /@-gis/: estimated (red) vs true (dashed) activations")
    print(f"wrote {out}/activations.csv, tracking_errors.csv, activations.png")
    return 0
