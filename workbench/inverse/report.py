"""Outputs of inverse runs: activation plots (one panel per muscle group, sounds marked), tracking-error
tables (thesis Table 4.2: mean of per-marker means +- SD), and CSV files."""

from __future__ import annotations

import csv
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from workbench.inverse.tracking import InverseResult
from workbench.types import StrPath


def write_activations_csv(result: InverseResult, path: StrPath) -> Path:
    """CSV: time (s), then one column per control."""
    path = Path(path)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time_s", *result.controls])
        for t, row in zip(result.times, result.activations):
            w.writerow([f"{t:.4f}", *(f"{a:.6f}" for a in row)])
    return path


def write_errors_csv(result: InverseResult, frame_times: np.ndarray, path: StrPath) -> Path:
    """CSV: frame, time, then the tracking error (mm) of every marker at that frame."""
    path = Path(path)
    e = result.frame_errors(frame_times)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["frame", "time_s", *[f"marker_{i}" for i in range(e.shape[1])]])
        for f, (t, row) in enumerate(zip(frame_times, e)):
            w.writerow([f + 1, f"{t:.4f}", *(f"{x:.4f}" for x in row)])
    return path


def tracking_table(rows: Mapping[str, tuple[float, float]]) -> str:
    """Plain-text table like thesis Table 4.2: case, mean +- SD (mm)."""
    lines = [f"{'case':<28} {'tracking error (mm)':>20}"]
    for name, (m, s) in rows.items():
        lines.append(f"{name:<28} {m:>10.3f} +- {s:<7.3f}")
    return "\n".join(lines)


def plot_activations(result: InverseResult, path: StrPath, truth: Mapping[str, np.ndarray] | None = None,
                     truth_times: np.ndarray | None = None, sounds: Mapping[str, float] | None = None,
                     frame_interval: float = 0.036, title: str = "") -> Path:
    """One panel per control: estimated activation (%) over time, truth dashed, sounds as vertical lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(result.controls)
    cols = 4
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.2 * rows), sharex=True, squeeze=False)
    frames = result.times / frame_interval + 1
    top = max(5.0, 100 * float(result.activations.max()) * 1.15)
    for j, name in enumerate(result.controls):
        ax = axes[j // cols][j % cols]
        ax.plot(frames, 100 * result.activations[:, j], color="tab:red", lw=1.6, label="estimated")
        if truth is not None and name in truth and truth_times is not None:
            ax.plot(truth_times / frame_interval + 1, 100 * truth[name], "k--", lw=1.0, label="true")
        for s, f in (sounds or {}).items():
            ax.axvline(f, color="0.7", lw=0.8)
            ax.text(f, top * 0.97, s, ha="center", va="top", fontsize=8, color="0.4")
        ax.set_title(name, fontsize=9)
        ax.set_ylim(0, top)
        ax.grid(alpha=0.3)
        if j % cols == 0:
            ax.set_ylabel("activation (%)")
        if j // cols == rows - 1:
            ax.set_xlabel("time frame")
    for j in range(n, rows * cols):
        axes[j // cols][j % cols].axis("off")
    if truth is not None:
        axes[0][0].legend(fontsize=7, loc="upper left")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
