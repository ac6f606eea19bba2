"""The whole tracking run on a cine folder: frame-0 source, propagation, fields, evaluation, files.

Layout of ``OUT``::

    tracking.json        per-frame figures (Dice %, MHD mm, field error mean / p95 mm), the summary
                         against the targets, settings and timings (format ``workbench-cine-tracking``)
    displacement.npz     the estimated fields in the inverse module's NPZ format (plus ``inside``)
    surfaces/NN.ply      the tracked tongue surface of every frame (one mesh, mm)

The fields come from the tagged stacks when the cine folder has them (:mod:`workbench.tracking.tags`:
harmonic phase tracking inside the tracked tongue, a divergence-penalised smooth fit) and
from the tracked surfaces alone otherwise (:func:`~workbench.tracking.motion.fields_from_surfaces`);
``field_method`` in ``tracking.json`` says which. With tags, the surface-only estimate is scored too
(``field_mean_surfaces``, ``field_p95_surfaces`` per frame), for comparison.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from workbench.errors import InputError
from workbench.tracking.cinedata import CineFolder, perturbed_source
from workbench.tracking.evaluate import evaluate, field_errors
from workbench.tracking.motion import fields_from_surfaces, save_fields
from workbench.tracking.propagate import ITERATIONS, PROPAGATE, Gesture, propagate
from workbench.tracking.tags import SURFACE_WEIGHT, fields_from_tags, tag_settings
from workbench.types import StrPath

TRACKING_FORMAT = "workbench-cine-tracking"
TOP_LEVEL = ("tracking.json", "displacement.npz", "surfaces")
#: issue #28's targets: propagated frames' Dice (%) without further gestures, field error (mm)
TARGETS = {"propagated_dice_min": 90.0, "field_error_mm": 1.0}


def summarise(rows: Sequence[Mapping[str, Any]], gesture_frames: Sequence[int]) -> dict[str, Any]:
    """Worst and mean figures over the propagated frames (those after 0 without gestures) and the
    field errors over every frame but 0, against :data:`TARGETS`."""
    prop = [r for r in rows if r["frame"] > 0 and r["frame"] not in set(gesture_frames)]
    moving = [r for r in rows if r["frame"] > 0]
    out: dict[str, Any] = {"frame0_dice": rows[0]["dice"], "frame0_mhd": rows[0]["mhd"]}
    if prop:
        out.update(propagated_dice_min=min(r["dice"] for r in prop),
                   propagated_dice_mean=float(np.mean([r["dice"] for r in prop])),
                   propagated_mhd_max=max(r["mhd"] for r in prop),
                   propagated_frames_meeting_dice=sum(r["dice"] >= TARGETS["propagated_dice_min"] for r in prop),
                   propagated_frames=len(prop))
    if moving:
        out.update(field_mean_max=max(r["field_mean"] for r in moving),
                   field_mean_mean=float(np.mean([r["field_mean"] for r in moving])),
                   field_p95_max=max(r["field_p95"] for r in moving),
                   frames_meeting_field=sum(r["field_mean"] <= TARGETS["field_error_mm"] for r in moving),
                   motion_mean_max=max(r["motion_mean"] for r in moving))
        if all("field_mean_surfaces" in r for r in moving):
            out.update(field_mean_max_surfaces=max(r["field_mean_surfaces"] for r in moving),
                       field_mean_mean_surfaces=float(np.mean([r["field_mean_surfaces"] for r in moving])))
    return out


def track_cine(cine_dir: StrPath, out: StrPath | None = None, *, frames: int | None = None,
               frame0_budget: int = 10, expert_budget: Mapping[int, int] | None = None,
               gestures: Mapping[int, Sequence[Gesture]] | None = None, seed: int = 0, force: bool = False,
               workers: int = 1, tags: bool = True, progress: Callable[[float, str], None] | None = None,
               command: str = "") -> dict[str, Any]:
    """Tracks the tongue through the first ``frames`` frames (default all) of ``cine_dir``.

    frame0_budget: the simulated expert's drags on frame 0 (on its truth surface); expert_budget: more
    such budgets per frame (frame -> drags); gestures: explicit engine commands per frame (see
    :func:`~workbench.tracking.propagate.propagate`); tags: use the cine's tagged stacks for the fields
    when it has them (False: the tracked surfaces only). Writes ``out`` (see the module docstring) when given.
    Returns the report (the content of ``tracking.json``).
    """
    report = progress or (lambda f, m: None)
    cine = CineFolder.open(cine_dir)
    n = cine.n_frames if frames is None else int(frames)
    if not 1 <= n <= cine.n_frames:
        raise InputError(f"frames must be in 1..{cine.n_frames}, got {n}", "frames")
    if frame0_budget < 0:
        raise InputError(f"the frame-0 gesture budget must be >= 0, got {frame0_budget}", "frame0_budget")
    budgets = {0: int(frame0_budget), **{int(k): int(v) for k, v in (expert_budget or {}).items()}}
    t0 = time.perf_counter()
    report(0.0, "frame-0 source")
    source = perturbed_source(cine, seed=seed)
    t_src = time.perf_counter() - t0
    t1 = time.perf_counter()
    prop = propagate(source, cine.stack, n, gestures=gestures, expert_budget=budgets, expert_truth=cine.tongue,
                     progress=lambda f, r: report(0.05 + 0.75 * (f + 1) / n, f"frame {f}"))
    t_prop = time.perf_counter() - t1
    t2 = time.perf_counter()
    series, inside = fields_from_surfaces(prop.vertices, prop.faces, cine.times[:n])
    t_field = time.perf_counter() - t2
    names = cine.tag_names if tags else ()
    t_tags = 0.0
    surface_series = series
    tag_info: dict[str, Any] | None = None
    if names:
        t4 = time.perf_counter()
        series, inside, tag_info = fields_from_tags(
            cine.tagged, names, cine.tag_spacing_mm, prop.vertices, prop.faces, cine.times[:n],
            surface_series=surface_series, progress=lambda f, m: report(min(0.85, 0.8 + 0.05 * f), f"tags: {m}"))
        t_tags = time.perf_counter() - t4
    report(0.85, "evaluation against the truth")
    t3 = time.perf_counter()
    rows = evaluate(cine, prop.vertices, prop.faces, series, workers=workers)
    for r, fr in zip(rows, prop.frames, strict=True):
        r.update(gestures=fr.gestures, iterations=fr.iterations, seconds=fr.seconds)
    if names:
        tf, taff, tin = cine.truth_fields()
        for r, e in zip(rows, field_errors(surface_series, tf[:n], taff, tin), strict=True):
            r.update(field_mean_surfaces=e["field_mean"], field_p95_surfaces=e["field_p95"])
    t_eval = time.perf_counter() - t3
    gesture_frames = sorted({f for f, b in budgets.items() if b > 0} | {int(f) for f in (gestures or {})})
    result: dict[str, Any] = {
        "format": TRACKING_FORMAT, "version": 1, "cine": str(cine.root), "n_frames": n, "command": command,
        "source": "the cine's frame-0 truth tongue under a known smooth deformation "
                  "(tracking.cinedata.smooth_perturbation), with its own image rendered by the cine acquisition "
                  "in the same head, seed " + str(seed),
        "frame0_gestures": budgets[0], "gesture_frames": gesture_frames,
        "field_method": "tags" if names else "surfaces",
        "field_method_note": (f"harmonic phase of the tagged stacks {', '.join(names)} inside the tracked tongue, "
                              "divergence-penalised smooth fit" + (" with the tracked surfaces' normal motion"
                                                                   if SURFACE_WEIGHT > 0 else "")
                              + " (tracking.tags)") if names else
                             ("the tracked surfaces only (tracking.motion.fields_from_surfaces)"
                              + ("; the cine has tagged stacks, not used" if cine.tag_names else
                                 "; the cine has no tagged stacks")),
        "settings": {"iterations": ITERATIONS, "propagate_overrides": PROPAGATE, "frame0_preset": "validated, no prior",
                     **({"tags": {**tag_settings(), **(tag_info or {})}} if names else {})},
        "targets": TARGETS, "summary": summarise(rows, gesture_frames), "frames": rows,
        "seconds": {"source": t_src, "propagation": t_prop, "fields": t_field, "tag_fields": t_tags,
                    "evaluation": t_eval,
                    "total": time.perf_counter() - t0},
    }
    if out is not None:
        _write(out, prop, series, inside, result, force, "cine track")
    report(1.0, "done")
    return result


def _write(out: StrPath, prop: Any, series: Any, inside: np.ndarray, result: dict[str, Any], force: bool,
           command: str) -> None:
    from workbench.imaging.io import write_surface
    from workbench.outputs import atomic_write_text, output_folder

    dest = output_folder(out, TOP_LEVEL, force=force, command=command)
    with dest as folder:
        surf = folder.file("surfaces")
        surf.mkdir()
        for fr in prop.frames:
            write_surface(fr.vertices, prop.faces, surf / f"{fr.frame:02d}.ply")
        save_fields(series, inside, folder.file("displacement.npz"))
        atomic_write_text(folder.file("tracking.json"), json.dumps(result, indent=1) + "\n")
        for name in TOP_LEVEL:
            folder.written(name)


def format_table(result: Mapping[str, Any]) -> str:
    """The per-frame table and the summary against the targets, as text."""
    cmp = all("field_mean_surfaces" in r for r in result["frames"])
    lines = [f"{'frame':>5} {'t s':>6} {'gest':>4} {'Dice %':>7} {'MHD mm':>7} {'field mean':>10} {'field p95':>9} "
             f"{'|u| mean':>8}" + (f" {'surf-only mean':>14}" if cmp else "")]
    for r in result["frames"]:
        lines.append(f"{r['frame']:>5} {r['time_s']:>6.3f} {r['gestures']:>4} {r['dice']:>7.1f} {r['mhd']:>7.2f} "
                     f"{r['field_mean']:>10.2f} {r['field_p95']:>9.2f} {r['motion_mean']:>8.2f}"
                     + (f" {r['field_mean_surfaces']:>14.2f}" if cmp else ""))
    s = result["summary"]
    lines.append(f"fields from: {result.get('field_method_note', 'the tracked surfaces')}")
    lines.append(f"frame 0: Dice {s['frame0_dice']:.1f} % after {result['frame0_gestures']} gestures")
    if "propagated_dice_min" in s:
        lines.append(f"propagated frames (no gestures): Dice min {s['propagated_dice_min']:.1f} %, mean "
                     f"{s['propagated_dice_mean']:.1f} %; {s['propagated_frames_meeting_dice']} of "
                     f"{s['propagated_frames']} >= {TARGETS['propagated_dice_min']:.0f} %")
    if "field_mean_max" in s:
        lines.append(f"field error: mean over frames {s['field_mean_mean']:.2f} mm, worst frame mean "
                     f"{s['field_mean_max']:.2f} mm, worst p95 {s['field_p95_max']:.2f} mm; "
                     f"{s['frames_meeting_field']} of {len(result['frames']) - 1} frames <= "
                     f"{TARGETS['field_error_mm']:.0f} mm (motion up to {s['motion_mean_max']:.2f} mm mean)")
    if "field_mean_mean_surfaces" in s:
        lines.append(f"surface-only field error for comparison: mean over frames {s['field_mean_mean_surfaces']:.2f} mm, "
                     f"worst frame mean {s['field_mean_max_surfaces']:.2f} mm")
    return "\n".join(lines)
