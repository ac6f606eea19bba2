"""Figure of a written cine phantom (:mod:`workbench.imaging.phantom.cine_writer`): the middle sagittal
slice of chosen frames' stacks with the truth tongue outline, and the activation pattern with the frames
marked."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from workbench.errors import InputError


def plot_cine(folder: str | Path, path: str | Path, frames: tuple[int, ...] = (0, 8, 12, 16, 21)) -> Path:
    """PNG of the cine subject in ``folder``: one panel per frame in ``frames`` (the stack's middle
    sagittal slice, y anterior to the right, z up, mm; the truth tongue's outline in that plane in red, the
    first frame's dashed yellow),
    then the activations over time (s) with the shown frames as vertical lines. Returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from workbench.imaging.io import read_volume

    folder = Path(folder)
    index_path = folder / "cine.json"
    if not index_path.is_file():
        raise InputError("not a cine phantom folder (no cine.json)", folder)
    index = json.loads(index_path.read_text())
    n = int(index["n_frames"])
    bad = [f for f in frames if not 0 <= f < n]
    if bad:
        raise InputError(f"frames {bad} outside 0..{n - 1}", "frames")
    fig, axes = plt.subplots(1, len(frames) + 1, figsize=(3.1 * len(frames) + 4.5, 3.4),
                             gridspec_kw={"width_ratios": [1.0] * len(frames) + [1.5]})
    lab0 = np.asarray(read_volume(folder / "frames" / f"{frames[0]:02d}" / "labels.nii.gz").data)
    for ax, f in zip(axes[:-1], frames, strict=True):
        d = folder / "frames" / f"{f:02d}"
        st = read_volume(d / "cine.nii.gz")
        lab = read_volume(d / "labels.nii.gz")
        s = st.shape[0] // 2
        x_mm = float(st.affine[0, 3] + s * st.affine[0, 0])
        sp = np.linalg.norm(st.affine[:3, :3], axis=0)
        o = st.affine[:3, 3]
        ext = (o[1] - 0.5 * sp[1], o[1] + (st.shape[1] - 0.5) * sp[1], o[2] - 0.5 * sp[2], o[2] + (st.shape[2] - 0.5) * sp[2])
        ax.imshow(np.asarray(st.data)[s].T, origin="lower", cmap="gray", vmin=0.0, vmax=0.8, extent=ext)
        li = int(np.clip(np.rint((x_mm - lab.affine[0, 3]) / lab.affine[0, 0]), 0, lab.shape[0] - 1))
        lsp = float(lab.affine[1, 1])
        yy = lab.affine[1, 3] + lsp * np.arange(lab.shape[1])
        zz = lab.affine[2, 3] + lsp * np.arange(lab.shape[2])
        ax.contour(yy, zz, (np.asarray(lab.data)[li] == 1).T.astype(float), [0.5], colors="r", linewidths=0.8)
        if f != frames[0]:
            ax.contour(yy, zz, (lab0[li] == 1).T.astype(float), [0.5], colors="y", linewidths=0.6,
                       linestyles="dashed")
        ax.set_title(f"frame {f} ({index['times_s'][f] * 1000:.0f} ms)", fontsize=9)
        ax.tick_params(labelsize=7)
    axes[0].set_ylabel("z (mm)", fontsize=8)
    ax = axes[-1]
    rows = (folder / "activations.csv").read_text().splitlines()
    names = rows[0].split(",")[1:]
    table = np.array([[float(x) for x in r.split(",")] for r in rows[1:]])
    for j, name in enumerate(names):
        ax.plot(table[:, 0], table[:, 1 + j], label=name)
    for f in frames:
        ax.axvline(index["times_s"][f], color="0.7", lw=0.8)
    for sound, f in index.get("sound_frames", {}).items():
        if f < n:
            ax.text(index["times_s"][f], ax.get_ylim()[1] * 0.95, f"/{sound}/", fontsize=8, ha="center")
    ax.set_xlabel("time (s)", fontsize=8)
    ax.set_ylabel("activation", fontsize=8)
    ax.legend(fontsize=7, ncol=2, loc="center right")
    ax.tick_params(labelsize=7)
    fig.suptitle("cine phantom: sagittal stacks (1.875 mm in-plane, 6 mm slices, own noise per frame), truth tongue "
                 "in red (frame 0 dashed yellow); the known activation pattern", fontsize=9)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out
