"""Writing the cine phantom (:mod:`workbench.imaging.phantom.cine`) to a folder, and reading its index.

Layout of ``OUT``::

    cine.json                      index: frames, times, grids, pattern, labels, timings (format
                                   ``workbench-cine-phantom``, version 1)
    activations.csv                time_s then one column per control, at the simulation steps
    activations_frames.csv         the same at the frame times
    displacement.npz               fields (T, I, J, K, 3) mm, affine, times, inside (the inverse module's
                                   NPZ format, plus the frame-0 tongue mask)
    frames/NN/cine.nii.gz          the frame's sagittal stack (1.875 x 1.875 mm in-plane, 6 mm slices)
    frames/NN/labels.nii.gz        truth labels on the fine isotropic grid
    frames/NN/tongue.ply, mandible.ply, hyoid.ply    truth surfaces (mm)
    frames/NN/tag_x.nii.gz, tag_y.nii.gz, tag_z.nii.gz
                                   tagged stacks (tags normal to x: axial; to y, z: sagittal), unless
                                   ``tags=False`` (:mod:`workbench.imaging.phantom.cine_tags`)
    cine.png                       frames 0, 8, 12, 16, 21 with the truth outline, and the activations

Everything is a function of the seed (the noise) and of the pattern (the motion): the same seed writes
the same images. The tagged stacks' noise has streams of its own: the cine stacks, labels, surfaces and
fields are the same with or without them.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from workbench.imaging.phantom.cine import (
    FIELD_MM,
    FINE_MM,
    INPLANE_MM,
    INTENSITY,
    LABELS,
    NOISE_SIGMA,
    SOUND_FRAMES,
    THICKNESS_MM,
    CineTruth,
    acquire_frame,
    displacement_fields,
    fine_grid,
    simulate_cine,
    truth_labels,
)
from workbench.imaging.volume import Volume

CINE_FORMAT = "workbench-cine-phantom"
TOP_LEVEL = ("cine.json", "activations.csv", "activations_frames.csv", "displacement.npz", "frames", "cine.png")


def frame_seed(seed: int, frame: int) -> np.random.Generator:
    """The noise generator of one frame (independent streams for every frame of every seed)."""
    return np.random.default_rng([int(seed), int(frame)])


def _compact(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    used = np.unique(f)
    remap = -np.ones(v.shape[0], dtype=np.int64)
    remap[used] = np.arange(used.size)
    return v[used], remap[f]


def _csv(times: np.ndarray, acts: dict[str, np.ndarray]) -> str:
    names = list(acts)
    rows = ["time_s," + ",".join(names)]
    for i, t in enumerate(times):
        rows.append(f"{t:.6g}," + ",".join(f"{acts[n][i]:.6g}" for n in names))
    return "\n".join(rows) + "\n"


def write_cine(out: str | Path, *, seed: int = 0, truth: CineTruth | None = None, force: bool = False,
               tags: bool = True, progress: Callable[[float, str], None] | None = None) -> dict[str, Any]:
    """Simulates (unless ``truth`` is given), renders and writes the cine subject into ``out`` (written
    whole or not at all), with the tagged stacks unless ``tags`` is False. Returns the index written to
    ``cine.json``."""
    from workbench.imaging.io import write_surface
    from workbench.imaging.phantom.cohort import save_volume
    from workbench.outputs import atomic_write_text, output_folder

    report = progress or (lambda f, m: None)
    dest = output_folder(out, TOP_LEVEL, force=force, command="phantom cine")
    t0 = time.perf_counter()
    if truth is None:
        truth = simulate_cine(progress=lambda f: report(0.5 * f, "forward FE simulation"))
    t_sim = time.perf_counter() - t0
    aff, shape = fine_grid(truth)
    t1 = time.perf_counter()
    t_tags = 0.0
    motion = None
    if tags:
        from workbench.imaging.phantom.cine_tags import TongueMotion

        motion = TongueMotion.of(truth, FINE_MM)
        t_tags += time.perf_counter() - t1
    tag_geometry: dict[str, Any] = {}
    with dest as folder:
        root = folder.file("frames")
        root.mkdir()
        stack_affine = None
        stack_shape: tuple[int, ...] = ()
        volumes = []
        for f in range(truth.n_frames):
            d = root / f"{f:02d}"
            d.mkdir()
            lab = truth_labels(truth, f, aff, shape)
            stack = acquire_frame(lab, aff, frame_seed(seed, f))
            stack = Volume(stack.data, stack.affine, {**stack.metadata, "frame": f, "time_s": float(truth.times[f])})
            stack_affine, stack_shape = stack.affine, stack.shape
            save_volume(stack, d / "cine.nii.gz")
            save_volume(Volume(lab, aff.copy(), {"kind": "labels", "labels": {str(k): v for k, v in LABELS.items()}}),
                        d / "labels.nii.gz")
            write_surface(*_compact(*truth.tongue_surface(f)), d / "tongue.ply")
            for b in ("mandible", "hyoid"):
                if b in truth.rest_bodies:
                    write_surface(*truth.body_surface(b, f), d / f"{b}.ply")
            if motion is not None:
                from workbench.imaging.phantom.cine_tags import acquire_tagged

                t_a = time.perf_counter()
                for name, vol in acquire_tagged(truth, f, lab, aff, motion, seed).items():
                    save_volume(vol, d / f"tag_{name}.nii.gz")
                    tag_geometry[name] = {"shape": list(vol.shape), "affine": np.asarray(vol.affine).tolist(),
                                          "orientation": vol.metadata["orientation"],
                                          "tag_direction": vol.metadata["tag_direction"]}
                t_tags += time.perf_counter() - t_a
            volumes.append(int((lab == 1).sum()))
            report(0.5 + 0.35 * (f + 1) / truth.n_frames, "rendering the frames")
        t_render = time.perf_counter() - t1 - t_tags
        t2 = time.perf_counter()
        fields, faff, inside = displacement_fields(truth)
        np.savez_compressed(folder.file("displacement.npz"), fields=fields, affine=faff, times=truth.times,
                            inside=inside)
        t_fields = time.perf_counter() - t2
        report(1.0, "displacement fields")
        atomic_write_text(folder.file("activations.csv"), _csv(truth.step_times, truth.activations))
        atomic_write_text(folder.file("activations_frames.csv"), _csv(truth.times, truth.frame_activations))
        index = {
            "format": CINE_FORMAT, "version": 1, "seed": int(seed), "n_frames": truth.n_frames,
            "times_s": truth.times.tolist(), "frame_interval_s": float(truth.times[1] - truth.times[0]),
            "sound_frames": SOUND_FRAMES,
            "model": "generic coupled tongue-jaw-hyoid model (workbench.anatomy.generic), bones coupled",
            "pattern": {c: list(v) for c, v in zip(truth.activations, _peaks(truth), strict=True)},
            "stack": {"orientation": "sagittal", "inplane_mm": INPLANE_MM, "slice_thickness_mm": THICKNESS_MM,
                      "shape": list(stack_shape),
                      "affine": None if stack_affine is None else np.asarray(stack_affine).tolist(),
                      "noise_sigma": NOISE_SIGMA, "intensity": {str(k): v for k, v in INTENSITY.items()}},
            "labels_grid": {"spacing_mm": FINE_MM, "shape": list(shape), "affine": aff.tolist(),
                            "labels": {str(k): v for k, v in LABELS.items()}},
            "field_grid": {"spacing_mm": FIELD_MM, "shape": list(fields.shape[1:4]), "affine": faff.tolist()},
            "tagged": _tag_index(tag_geometry) if motion is not None else None,
            "tongue_label_voxels": volumes,
            "seconds": {"simulation": t_sim, "render_and_write": t_render, "tags": t_tags, "fields": t_fields,
                        "total": time.perf_counter() - t0},
        }
        atomic_write_text(folder.file("cine.json"), json.dumps(index, indent=1) + "\n")
        from workbench.imaging.phantom.cine_figure import plot_cine

        assert folder.path is not None
        plot_cine(folder.path, folder.file("cine.png"), tuple(f for f in (0, 8, 12, 16, 21) if f < truth.n_frames))
        for name in TOP_LEVEL:
            folder.written(name)
    return index


def _tag_index(geometry: dict[str, Any]) -> dict[str, Any]:
    from workbench.imaging.phantom.cine_tags import TAG_SPACING_MM, TAG_T1_S

    return {"files": "frames/NN/tag_{name}.nii.gz", "spacing_mm": TAG_SPACING_MM, "t1_s": TAG_T1_S,
            "modulation": "rho (1 - a + a (1 + cos(2 pi X_d / spacing)) / 2), a = exp(-t / T1), X the frame-0 "
                          "position of the tissue", "noise_sigma": NOISE_SIGMA, "acquisitions": geometry}


def _peaks(truth: CineTruth) -> list[tuple[float, float]]:
    """(peak activation, time of the peak s) of each control."""
    out = []
    for v in truth.activations.values():
        i = int(np.argmax(v))
        out.append((float(v[i]), float(truth.step_times[i])))
    return out
