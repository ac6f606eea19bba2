"""``workbench demo inverse``: the built-in ground-truth case, end to end, with its figures.

With ``--with-jaw`` (``args.with_jaw``) the case runs on the coupled tongue-jaw-hyoid model: a tongue
exciter pattern plus a jaw opener (AD) and a jaw closer (AT), tracked on the tongue markers and on the
lower incisor and hyoid, with the tongue exciters and the jaw-hyoid muscle groups estimated.
"""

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
    from workbench.inverse.run import (
        ALL_JAW_EXCITERS,
        JAW_EXCITERS,
        TONGUE_EXCITERS,
        run_synthetic,
        smoothness,
    )
    from workbench.inverse.synthetic import SOUND_FRAMES

    with_jaw = bool(getattr(args, "with_jaw", False))
    out = Path(getattr(args, "out", None) or "inverse-demo")
    out.mkdir(parents=True, exist_ok=True)
    alpha = float(getattr(args, "alpha", 1e-3) or 1e-3)
    beta = float(getattr(args, "beta", 1e-3) or 1e-3)
    n_frames = int(getattr(args, "frames", 26) or 26)
    controls = None
    if with_jaw:
        jaw = ALL_JAW_EXCITERS if getattr(args, "jaw_exciters", "default") == "all" else JAW_EXCITERS
        controls = (*TONGUE_EXCITERS, *jaw)
    from workbench.progress import ProgressBar

    bar = ProgressBar()
    rep = run_synthetic(alpha=alpha, beta=beta, seed=int(getattr(args, "seed", 0) or 0), progress=bar,
                        with_jaw=with_jaw, controls=controls, n_frames=n_frames)
    bar.done()
    res = rep.result
    model = "coupled tongue-jaw-hyoid model (TMJ, bite stop)" if with_jaw else "built-in generic model"
    bones = f" + bone points {', '.join(rep.body_points)}" if rep.body_points else ""
    print(f"synthetic /@-gis/-like case on the {model}: {n_frames} frames, 36 ms, 32 markers (left half){bones}, "
          f"noise {rep.settings['noise_mm']} mm")
    print(f"forward simulation {rep.seconds_forward:.1f} s, inverse {rep.seconds_inverse:.1f} s "
          f"({len(res.times) - 1} steps of {rep.settings['h'] * 1000:.0f} ms, {len(res.controls)} exciters)")
    rows = {"tracking vs measured (mm)": (rep.tracking_mean, rep.tracking_sd)}
    if rep.bone_tracking is not None:
        rows["  tongue markers"] = rep.tongue_tracking
        rows["  bone points"] = rep.bone_tracking
    print(tracking_table(rows))
    print(f"markers vs noise-free truth: {rep.truth_error_mean:.3f} mm")
    print(f"activation RMSE vs the true pattern: {rep.activation_rmse:.4f}   smoothness "
          f"{smoothness(res.activations, rep.settings['h']):.3f} 1/s   flagged steps: {len(res.flagged_steps)}")
    truth_peaks = {c: float(v.max()) for c, v in rep.case.true_activations.items()}
    for c, v in rep.per_control_rmse.items():
        true = f"  (true peak {truth_peaks[c]:.3f})" if c in truth_peaks else ""
        print(f"  {c:<6} RMSE {v:.4f}  peak {res.activations[:, res.controls.index(c)].max():.3f}{true}")
    stem = "jaw_" if with_jaw else ""
    write_activations_csv(res, out / f"{stem}activations.csv")
    write_errors_csv(res, rep.case.frame_times, out / f"{stem}tracking_errors.csv")
    what = "tongue + jaw" if with_jaw else "synthetic"
    plot_activations(res, out / f"{stem}activations.png", rep.case.true_activations, rep.case.step_times,
                     sounds={k: v for k, v in SOUND_FRAMES.items() if v <= n_frames},
                     title=f"{what} /@-gis/: estimated (red) vs true (dashed) activations")
    print(f"wrote {out}/{stem}activations.csv, {stem}tracking_errors.csv, {stem}activations.png")
    return 0
