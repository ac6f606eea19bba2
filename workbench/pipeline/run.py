"""The whole chain on a cine series in one run: tracking, subject model, inverse, acoustics, report.

Stages (each timed; progress through one ``progress(fraction, message)``):

1. ``tracking``: frame-0 segmentation with the simulated expert's gestures, propagation through the frames,
   displacement fields (:func:`workbench.tracking.run.track_cine`, written to ``OUT/tracking``);
2. ``subject_model``: the subject FE model built from the tracked frame-0 surface by the meshing and
   registration path (:func:`workbench.pipeline.inverse.build_subject`);
3. ``inverse``: activations from the estimated fields at markers inside the tongue
   (:func:`workbench.pipeline.inverse.invert_from_images`);
4. ``acoustics``: the airway of every frame from its image and from the truth labels, area functions,
   formants F1-F3 and the audio of both (:mod:`workbench.pipeline.airway_frames`);
5. ``report``: ``results.json`` and ``report.html`` (:mod:`workbench.pipeline.report`).

The truth of the cine folder is read only to score the stages. Layout of ``OUT``::

    results.json      every figure, against the truth and the issue's targets, with the stage times
                      (format ``workbench-pipeline``, version 1)
    report.html       the report page (figures embedded)
    tracking/         the tracking run (tracking.json, displacement.npz, surfaces/)
    subject/          the subject model folder (workbench mesh subject format)
    activations.csv   estimated activations per step
    audio_image.wav, audio_truth.wav   the utterance synthesized from the image and the truth airways
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from workbench.errors import InputError
from workbench.imaging.volume import dice as mask_dice
from workbench.types import StrPath

PIPELINE_FORMAT = "workbench-pipeline"
#: issue #28's targets
TARGETS = {
    "frame0_dice_pct": 92.0, "frame0_gestures_max": 10, "propagated_dice_pct": 90.0, "field_error_mm": 1.0,
    "activation_rmse": 0.05, "formant_error_pct": 5.0,
}
#: what the solution shares with the truth, and what it does not (stated in the report)
SHARED = [
    "the generic anatomy family: the truth's subject model is the generic tongue-jaw-hyoid model itself; the "
    "solution's is that generic model registered onto the segmented frame-0 surface (its bones, jaw muscles "
    "and TMJ follow the registration's similarity transform)",
    "the FE material law and constants, the muscle definitions (bundles, exciters), the 10 ms time step",
    "the frame-0 segmentation's source tongue is the truth's frame-0 tongue under a known smooth deformation, "
    "in the same head, imaged by the same protocol (workbench cine track)",
    "the simulated expert's 10 gestures on frame 0 are placed from the truth surface",
    "the tagged stacks (when the cine has them) are rendered from the same FE motion as the truth field "
    "(tag planes carried by it); the tracking reads the images, never the truth field",
    "the airway segmentation's threshold fraction and section growth were chosen on frames 0 and 16 of the "
    "seed-0 cine",
    "the label grid's extent (it cuts the airway at the same height for the image and the truth airway)",
]
NOT_SHARED = [
    "the FE mesh: the solution meshes the tracked frame-0 surface (mixed elements) and registers the generic "
    "tongue onto it; the truth used the generic hexahedral mesh",
    "the markers: points of a grid inside the tracked tongue, embedded in the subject mesh, not truth nodes",
    "the motion: the displacement fields estimated from the images (the tagged stacks' harmonic phase with the "
    "tracked surfaces, or the tracked surfaces alone when the cine has no tags), not the node displacements",
    "the airway: segmented from each frame's image, not the truth label",
    "frames 1.. get no gestures and no truth",
]


@dataclass
class PipelineOptions:
    """Settings of :func:`run_pipeline`.

    frames: the first N frames (default all); gestures: the simulated expert's drags on frame 0;
    element_size: mm, the subject model's elements; n_markers: markers in the tongue; acoustics: run
    stage 4; audio_fs: Hz; seed: of the frame-0 source; reuse_tracking: keep ``OUT/tracking`` when it holds
    a run with the same frames, gestures and seed (its own time is reported, marked reused).
    """

    frames: int | None = None
    gestures: int = 10
    element_size: float = 8.0
    n_markers: int = 32
    acoustics: bool = True
    audio_fs: int = 22050
    seed: int = 0
    reuse_tracking: bool = False
    command: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


class Stages:
    """Times the stages and maps each stage's progress onto the whole run's."""

    def __init__(self, weights: dict[str, float], progress: Callable[[float, str], None] | None,
                 log: Callable[[str], None] | None) -> None:
        total = sum(weights.values())
        self.spans: dict[str, tuple[float, float]] = {}
        lo = 0.0
        for name, w in weights.items():
            self.spans[name] = (lo, lo + w / total)
            lo += w / total
        self.progress = progress or (lambda f, m: None)
        self.log = log or (lambda m: None)
        self.seconds: dict[str, float] = {}
        self._t0 = 0.0
        self._name = ""

    def start(self, name: str) -> Callable[[float, str], None]:
        self._name = name
        self._t0 = time.perf_counter()
        lo, hi = self.spans[name]
        self.log(f"stage {name} ...")
        self.progress(lo, name)
        return lambda f, m: self.progress(lo + (hi - lo) * min(max(f, 0.0), 1.0), f"{name}: {m}")

    def end(self) -> float:
        dt = time.perf_counter() - self._t0
        self.seconds[self._name] = dt
        self.log(f"stage {self._name}: {dt:.1f} s")
        return dt


def _prepare_out(out: StrPath, force: bool) -> Path:
    dest = Path(out)
    if dest.exists() and not dest.is_dir():
        raise InputError(f"{dest} exists and is not a folder", "--out")
    if dest.is_dir() and any(dest.iterdir()) and not (dest / "results.json").is_file() and not force:
        raise InputError(f"{dest} holds other files; give an empty folder or --force", "--out")
    dest.mkdir(parents=True, exist_ok=True)
    return dest


def run_pipeline(cine_dir: StrPath, out: StrPath, options: PipelineOptions | None = None, *, force: bool = False,
                 progress: Callable[[float, str], None] | None = None,
                 log: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Runs every stage on the cine folder ``cine_dir`` into ``out``; returns the results (``results.json``)."""
    from workbench.pipeline.inverse import ImageInverseOptions, build_subject, invert_from_images
    from workbench.tracking.cinedata import CineFolder
    from workbench.tracking.run import track_cine

    opt = options or PipelineOptions()
    cine = CineFolder.open(cine_dir)
    n = cine.n_frames if opt.frames is None else int(opt.frames)
    if not 2 <= n <= cine.n_frames:
        raise InputError(f"frames must be in 2..{cine.n_frames}, got {n}", "frames")
    dest = _prepare_out(out, force)
    weights = {"tracking": 4.0 * n / 26 + 0.5, "subject_model": 1.0, "inverse": 3.0 * n / 26 + 0.2,
               "acoustics": (2.0 * n / 26 + 0.1) if opt.acoustics else 0.0, "report": 0.1}
    st = Stages({k: v for k, v in weights.items() if v > 0}, progress, log)
    t_all = time.perf_counter()

    p = st.start("tracking")
    track = _reusable_tracking(dest / "tracking", n, opt) if opt.reuse_tracking else None
    if track is None:
        track = track_cine(cine.root, dest / "tracking", frames=n, frame0_budget=opt.gestures, seed=opt.seed,
                           force=True, progress=p, command=opt.command)
        st.end()
    else:
        st.end()
        st.seconds["tracking"] = float(track["seconds"]["total"])
        st.log(f"stage tracking reused from {dest / 'tracking'} ({st.seconds['tracking']:.0f} s when it ran)")

    p = st.start("subject_model")
    from workbench.imaging.io import read_surface

    v0, f0 = read_surface(dest / "tracking" / "surfaces" / "00.ply")
    inv_opt = ImageInverseOptions(element_size=opt.element_size, n_markers=opt.n_markers)
    subject = build_subject(np.asarray(v0), np.asarray(f0), inv_opt, progress=p)
    subject.save(dest / "subject")
    st.end()

    p = st.start("inverse")
    inv = invert_from_images(cine.root, dest / "tracking", inv_opt, frames=n, subject=subject, progress=p)
    _write_activations(dest / "activations.csv", inv)
    st.end()

    acoustics: dict[str, Any] | None = None
    airways = None
    if opt.acoustics:
        p = st.start("acoustics")
        acoustics, airways = _acoustics(cine, n, dest, opt.audio_fs, p)
        st.end()

    p = st.start("report")
    results = _results(cine, n, opt, track, inv, acoustics, st.seconds)
    results["seconds"]["total"] = time.perf_counter() - t_all
    from workbench.pipeline.report import write_report

    (dest / "results.json").write_text(json.dumps(results, indent=1) + "\n", encoding="utf-8")
    write_report(dest, results, inv, airways)
    st.end()
    results["seconds"] = {**st.seconds, "total": time.perf_counter() - t_all}
    (dest / "results.json").write_text(json.dumps(results, indent=1) + "\n", encoding="utf-8")
    p(1.0, "done")
    return results


def _reusable_tracking(path: Path, n: int, opt: PipelineOptions) -> dict[str, Any] | None:
    """The tracking run in ``path`` if it was made with these frames, gestures and seed, else None."""
    f = path / "tracking.json"
    if not f.is_file() or not (path / "displacement.npz").is_file():
        return None
    try:
        old = json.loads(f.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    same = (old.get("n_frames") == n and old.get("frame0_gestures") == opt.gestures
            and str(old.get("source", "")).endswith(f"seed {opt.seed}"))
    if same:
        old["reused"] = True
    return old if same else None


def _write_activations(path: Path, inv: Any) -> None:
    res = inv.result
    lines = ["time_s," + ",".join(res.controls)]
    for k, t in enumerate(res.times):
        lines.append(f"{t:.4f}," + ",".join(f"{a:.5f}" for a in res.activations[k]))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _acoustics(cine: Any, n: int, dest: Path, fs: int, progress: Callable[[float, str], None]
               ) -> tuple[dict[str, Any], tuple[list[Any], list[Any]]]:
    from workbench.acoustics.timedomain import write_wav
    from workbench.pipeline.airway_frames import formant_errors, image_airway, truth_airway, utterance_audio

    grid = cine.index["labels_grid"]
    aff = np.asarray(grid["affine"], dtype=float)
    shape = tuple(int(s) for s in grid["shape"])
    img, tru, dice = [], [], []
    for k in range(n):
        a = image_airway(cine.stack(k), aff, shape)  # type: ignore[arg-type]
        b = truth_airway(cine.labels(k))
        img.append(a)
        tru.append(b)
        dice.append(_dice(a.tract, b.tract))
        progress(0.8 * (k + 1) / n, f"airway frame {k}")
    fi = np.array([a.formants for a in img])
    ft = np.array([b.formants for b in tru])
    err = formant_errors(fi, ft)
    times = cine.times[:n]
    progress(0.85, "audio")
    audio: dict[str, Any] = {}
    for name, aws in (("image", img), ("truth", tru)):
        try:
            x, rate = utterance_audio(aws, times, fs=fs)
        except Exception as exc:  # noqa: BLE001 - a failed synthesis is reported, the rest stands
            audio[name] = {"error": f"{type(exc).__name__}: {exc}"}
            continue
        write_wav(dest / f"audio_{name}.wav", x, rate)
        audio[name] = {"file": f"audio_{name}.wav", "fs": rate, "seconds": float(len(x) / rate)}
    for a in img + tru:
        object.__setattr__(a, "tract", None)  # the masks are not needed any more
    rows = []
    for k in range(n):
        rows.append({"frame": k, "time_s": float(times[k]), "image_hz": fi[k].tolist(), "truth_hz": ft[k].tolist(),
                     "error_pct": err[k].tolist(), "airway_dice": dice[k],
                     "length_mm": {"image": img[k].length_mm, "truth": tru[k].length_mm},
                     "volume_cm3": {"image": img[k].volume_mm3 / 1e3, "truth": tru[k].volume_mm3 / 1e3}})
    absd = np.abs(err)
    summary = {"mean_abs_error_pct": absd.mean(axis=0).tolist(), "max_abs_error_pct": absd.max(axis=0).tolist(),
               "frames_within_target": int(np.sum(np.all(absd <= TARGETS["formant_error_pct"], axis=1))),
               "airway_dice_mean": float(np.mean(dice)), "airway_dice_min": float(np.min(dice))}
    return {"frames": rows, "summary": summary, "audio": audio}, (img, tru)


def _dice(a: np.ndarray | None, b: np.ndarray | None) -> float:
    """Dice (%) of two airway masks (:func:`workbench.imaging.volume.dice`); NaN when either is missing or
    both are empty (no airway found is no agreement)."""
    if a is None or b is None or not (a.any() or b.any()):
        return float("nan")
    return 100.0 * mask_dice(a, b)


def _met(value: float, target: float, smaller: bool = True) -> bool:
    return bool(np.isfinite(value) and (value <= target if smaller else value >= target))


def _results(cine: Any, n: int, opt: PipelineOptions, track: dict[str, Any], inv: Any,
             acoustics: dict[str, Any] | None, seconds: dict[str, float]) -> dict[str, Any]:
    rows = track["frames"]
    s = track["summary"]
    inv_sum = inv.summary()
    targets: list[dict[str, Any]] = [
        {"figure": "frame-0 tongue Dice %", "target": f">= {TARGETS['frame0_dice_pct']:.0f} after <= "
                                                       f"{TARGETS['frame0_gestures_max']} gestures",
         "reached": s["frame0_dice"], "gestures": track["frame0_gestures"],
         "met": _met(s["frame0_dice"], TARGETS["frame0_dice_pct"], False)
         and track["frame0_gestures"] <= TARGETS["frame0_gestures_max"]},
    ]
    if "propagated_dice_min" in s:
        targets.append({"figure": "propagated frames' Dice % (min)", "target": f">= {TARGETS['propagated_dice_pct']:.0f}",
                        "reached": s["propagated_dice_min"],
                        "met": _met(s["propagated_dice_min"], TARGETS["propagated_dice_pct"], False)})
    if "field_mean_max" in s:
        targets.append({"figure": "field error mm (worst frame mean)", "target": f"<= {TARGETS['field_error_mm']}",
                        "reached": s["field_mean_max"], "mean_over_frames": s["field_mean_mean"],
                        "met": _met(s["field_mean_max"], TARGETS["field_error_mm"])})
    targets.append({"figure": "activation RMSE (all estimated exciters)", "target": f"<= {TARGETS['activation_rmse']}",
                    "reached": inv.activation_rmse, "driven_only": inv.pattern_rmse,
                    "met": _met(inv.activation_rmse, TARGETS["activation_rmse"])})
    if acoustics is not None:
        worst = float(max(acoustics["summary"]["max_abs_error_pct"]))
        targets.append({"figure": "F1-F3 error % (worst frame and formant)",
                        "target": f"<= {TARGETS['formant_error_pct']:.0f}", "reached": worst,
                        "mean_abs": acoustics["summary"]["mean_abs_error_pct"],
                        "met": _met(worst, TARGETS["formant_error_pct"])})
    return {
        "format": PIPELINE_FORMAT, "version": 1, "command": opt.command, "cine": str(cine.root), "n_frames": n,
        "settings": {"frames": n, "gestures": opt.gestures, "element_size_mm": opt.element_size,
                     "n_markers": opt.n_markers, "seed": opt.seed, "acoustics": opt.acoustics},
        "segmentation": {"frames": [{k: r[k] for k in ("frame", "time_s", "gestures", "dice", "mhd")} for r in rows],
                         "summary": {k: v for k, v in s.items() if not k.startswith(("field", "frames_meeting_field",
                                                                                    "motion"))},
                         "structures": {"tongue": {"dice": s["frame0_dice"], "mhd": s["frame0_mhd"]}}},
        "field": {"frames": [{k: r[k] for k in ("frame", "time_s", "field_mean", "field_p95", "motion_mean")}
                             for r in rows],
                  "summary": {k: v for k, v in s.items() if k.startswith(("field", "frames_meeting_field", "motion"))},
                  "method": track.get("field_method", "surfaces")},
        "inverse": inv_sum,
        "acoustics": acoustics,
        "targets": targets,
        "shared_with_truth": SHARED, "not_shared": NOT_SHARED,
        "seconds": dict(seconds),
        "python": sys.version.split()[0],
    }
