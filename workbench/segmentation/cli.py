"""``workbench segment`` and ``workbench protocol segmentation``."""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import fields
from pathlib import Path
from typing import Any

from workbench.errors import InputError
from workbench.segmentation.params import EngineParams


def _add_engine_args(p: argparse.ArgumentParser) -> None:
    from workbench.segmentation.params import preset_params

    g = p.add_argument_group("engine parameters (each overrides --preset; in brackets the validated preset's "
                             "value without a prior, then the thesis preset's)")
    d = EngineParams()
    v = preset_params("validated")
    for f in fields(EngineParams):
        default = getattr(d, f.name)
        kind: Any = type(default) if default is not None else float
        g.add_argument(f"--{f.name.replace('_', '-')}", dest=f"engine_{f.name}", type=kind, default=None,
                       help=f"[{getattr(v, f.name)}; thesis {default}]")


def _engine_from_args(args: argparse.Namespace, prior: bool = False) -> EngineParams:
    """The engine parameters of ``--preset`` (with or without a shape prior) and the flags given on top."""
    from workbench.segmentation.params import preset_params

    vals = {f.name: getattr(args, f"engine_{f.name}") for f in fields(EngineParams)
            if getattr(args, f"engine_{f.name}") is not None}
    return preset_params(getattr(args, "preset", "thesis"), prior=prior, **vals)


def _resolve_preset(args: argparse.Namespace) -> None:
    """Fills ``--prealign``, ``--init-iterations`` and ``--deform-iterations`` left unset from ``--preset``."""
    from workbench.segmentation.params import PRESET_ITERATIONS, PRESET_PREALIGN

    if args.prealign is None:
        args.prealign = PRESET_PREALIGN[args.preset]
    for name, value in PRESET_ITERATIONS[args.preset].items():
        if getattr(args, name) is None:
            setattr(args, name, value)


def _read_clicks(path: str) -> list[Any]:
    """The gestures of a clicks file (:func:`workbench.segmentation.gestures.parse_gestures`): points,
    drags and outside/inside marks; a bad item is refused naming the file and the item."""
    from workbench.segmentation.gestures import parse_gestures

    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"cannot read clicks: {exc}", p) from exc
    try:
        return parse_gestures(doc)
    except InputError as exc:
        raise InputError(exc.problem, p) from exc


#: a tongue is 30-120 mm across; beyond this factor of that range the surface is in other units
SIZE_RANGE_MM = (30.0, 120.0)
SIZE_REFUSE_FACTOR = 10.0


def check_surface_placement(vertices: Any, target: Any, source: str, check_fov: bool = True) -> list[str]:
    """Refuses a source surface whose size shows it is not in mm, or (``check_fov``) that lies wholly
    outside the target's field of view; returns notes for milder doubts.

    vertices: (n, 3) world mm; target: the target Volume. Raises :class:`InputError` naming ``source``.
    """
    import numpy as np

    v = np.asarray(vertices, dtype=np.float64)
    size = float(np.max(v.max(axis=0) - v.min(axis=0)))
    lo, hi = SIZE_RANGE_MM
    notes = []
    if not lo / SIZE_REFUSE_FACTOR <= size <= hi * SIZE_REFUSE_FACTOR:
        raise InputError(f"the surface is {size:.3g} units across, but surfaces are read in mm and a tongue is "
                         f"{lo:g}-{hi:g} mm across (a surface in metres or micrometres?)", source)
    if not lo <= size <= hi:
        notes.append(f"the source surface is {size:.1f} mm across; a tongue is usually {lo:g}-{hi:g} mm")
    if check_fov:
        inside = float(np.mean(target.contains(v)))
        tlo, thi = target.bounds()
        where = f"the target's field of view spans {np.round(tlo, 1).tolist()} .. {np.round(thi, 1).tolist()} mm"
        if inside == 0.0:
            vlo, vhi = v.min(axis=0), v.max(axis=0)
            gap = float(np.linalg.norm(np.maximum(0.0, np.maximum(tlo - vhi, vlo - thi))))
            raise InputError(f"the surface lies outside the target image ({where}; the surface spans "
                             f"{np.round(vlo, 1).tolist()} .. {np.round(vhi, 1).tolist()} mm, {gap:.0f} mm away); "
                             "check the target's affine or use --prealign", source)
        if inside < 0.5:
            notes.append(f"only {100 * inside:.0f} % of the source surface lies inside the target image ({where})")
    return notes


def _read_ground_truth(path: str, target: Any) -> tuple[Any, Any]:
    """The ground truth before the work starts: ('surface', (v, f)) or ('labels', Volume), checked."""
    from workbench.imaging.io import read_surface, read_volume

    gt = Path(path)
    if gt.name.lower().endswith((".stl", ".ply", ".obj")):
        return "surface", read_surface(gt)
    labels = read_volume(gt)
    if labels.shape != target.shape:
        raise InputError(f"ground-truth label map shape {labels.shape} differs from the target's {target.shape}", gt)
    return "labels", labels


def cmd_segment(args: argparse.Namespace) -> int:
    import numpy as np

    from workbench.imaging.io import read_surface, read_volume, write_surface, write_volume
    from workbench.outputs import output_folder
    from workbench.segmentation import metrics as M
    from workbench.segmentation.engine import SegmentationModel
    from workbench.segmentation.remesh import check_closed_surface
    from workbench.segmentation.source import SourceModel

    structure = getattr(args, "structure", "tongue")
    if structure != "tongue":
        return _segment_structure(args, structure)
    if not args.source_image or not args.source_surface:
        raise InputError("--source-image and --source-surface are required for the tongue (the other "
                         "structures start from the generic model's template)", "--source-surface")
    # everything that can be checked is checked before the registration runs
    _resolve_preset(args)
    params = _engine_from_args(args, prior=bool(args.prior))
    clicks = _read_clicks(args.clicks) if args.clicks else []
    surface_name = f"surface.{args.surface_format}"
    dest = output_folder(args.out, [surface_name, "labels.nii.gz", "session.json"], force=args.force,
                         command="segment")
    t0 = time.perf_counter()
    target = read_volume(args.target)
    raw_vertices, raw_faces = read_surface(args.source_surface)
    check_closed_surface(raw_vertices, raw_faces, args.source_surface)
    for note in check_surface_placement(raw_vertices, target, args.source_surface,
                                        check_fov=args.prealign == "none"):
        print(f"note: {note}", file=sys.stderr)
    source = SourceModel.from_files(args.source_image, args.source_surface, n_vertices=args.n_vertices)
    truth = _read_ground_truth(args.ground_truth, target) if args.ground_truth else None
    inputs = {**source.origin, "target": {"path": str(Path(args.target).resolve())}}
    if args.prior:
        from workbench.segmentation.shape_prior import ShapePrior

        source.prior = ShapePrior.load(args.prior)
        source.check_prior(source.prior)
        inputs["prior"] = {"path": str(Path(args.prior).resolve())}
        if source.prior.appearance is None and params.appearance == "model" and args.engine_appearance is None:
            # a prior without an appearance model (built without --images): the source's own profiles
            params = params.updated(appearance="source")
        if params.prior_blend == 0:
            print("note: --prior given but --prior-blend is 0, so the prior has no effect")
    model = SegmentationModel(source, target, params, inputs=inputs)
    t_load = time.perf_counter() - t0
    t1 = time.perf_counter()
    model.auto_register(init_iterations=args.init_iterations, deform_iterations=args.deform_iterations,
                        prealign=args.prealign)
    t_auto = time.perf_counter() - t1
    if clicks:
        from workbench.segmentation.gestures import apply_gestures

        apply_gestures(model, clicks)
        model.converge(max_iterations=args.click_iterations)
    labels = M.rasterize(model.vertices, model.faces, target)
    if not np.any(np.asarray(labels.data)):
        raise InputError("the segmented surface covers no voxel of the target image (it ended outside the "
                         "field of view); nothing written", args.target)
    with dest as folder:
        write_surface(model.vertices, model.faces, folder.file(surface_name))
        folder.written(surface_name)
        write_volume(labels, folder.file("labels.nii.gz"))
        folder.written("labels.nii.gz")
        model.save_session(folder.file("session.json"))
        folder.written("session.json")
    out = dest.out
    print(f"loaded in {t_load:.1f} s; automatic registration {model.iteration} iterations in {t_auto:.2f} s; "
          f"{len(clicks)} click(s)")
    print(f"wrote {out / surface_name}, {out / 'labels.nii.gz'}, {out / 'session.json'}")
    if truth is not None:
        kind, value = truth
        if kind == "surface":
            gv, gf = value
            gt_labels = M.rasterize(gv, gf, target)
        else:
            from skimage.measure import marching_cubes

            gt_labels = value
            mask = (np.asarray(gt_labels.data) > 0).astype(np.float32)
            verts, faces, _, _ = marching_cubes(np.pad(mask, 1), 0.5)
            gv = gt_labels.voxel_to_world(verts - 1.0)
            gf = faces[:, ::-1].astype(np.int64)
        mhd = M.mhd(model.vertices, gv, model.faces, gf)
        d = M.dice(labels, gt_labels)
        print(f"Dice {100 * d:.2f} %  MHD {mhd:.3f} mm")
    return 0


def _segment_structure(args: argparse.Namespace, structure: str) -> int:
    """``workbench segment --structure mandible|hyoid|airway``: the generic model's template of the
    structure on the target (:mod:`workbench.segmentation.structures`), the same gestures, the same
    outputs; the structure's own engine overrides, then the flags given on top."""
    import numpy as np

    from workbench.imaging.io import read_volume, write_surface, write_volume
    from workbench.outputs import output_folder
    from workbench.segmentation import structures as S

    if args.source_image or args.source_surface or args.prior:
        raise InputError(f"the {structure} starts from the generic model's template: give no --source-image, "
                         "--source-surface or --prior", "--structure")
    vals = {f.name: getattr(args, f"engine_{f.name}") for f in fields(EngineParams)
            if getattr(args, f"engine_{f.name}") is not None}
    params = S.structure_params(structure, **vals)
    clicks = _read_clicks(args.clicks) if args.clicks else []
    surface_name = f"surface.{args.surface_format}"
    dest = output_folder(args.out, [surface_name, "labels.nii.gz", "session.json"], force=args.force,
                         command="segment")
    target = read_volume(args.target)
    truth = _read_ground_truth(args.ground_truth, target) if args.ground_truth else None
    t0 = time.perf_counter()
    res = S.segment_structure(target, structure, clicks, params=params, prealign=args.prealign,
                              init_iterations=args.init_iterations, deform_iterations=args.deform_iterations,
                              click_iterations=args.click_iterations)
    if not np.any(np.asarray(res.labels.data)):
        raise InputError(f"the segmented {structure} covers no voxel of the target image; nothing written",
                         args.target)
    res.model._inputs_desc["target"] = {"path": str(Path(args.target).resolve())}
    with dest as folder:
        write_surface(res.vertices, res.faces, folder.file(surface_name))
        folder.written(surface_name)
        write_volume(res.labels, folder.file("labels.nii.gz"))
        folder.written("labels.nii.gz")
        res.model.save_session(folder.file("session.json"))
        folder.written("session.json")
    out = dest.out
    print(f"{structure}: {res.iterations} iterations in {time.perf_counter() - t0:.2f} s; {len(clicks)} click(s)")
    print(f"wrote {out / surface_name}, {out / 'labels.nii.gz'}, {out / 'session.json'}")
    if truth is not None:
        kind, value = truth
        from workbench.segmentation.metrics import rasterize

        gt = rasterize(value[0], value[1], target) if kind == "surface" else value
        surface = (np.asarray(value[0], dtype=float), np.asarray(value[1], dtype=np.int64)) if kind == "surface" else None
        r = S.score(res.labels, gt, res.vertices, res.faces, surface)
        print(f"Dice {r['dice']:.2f} %  MHD {r['mhd']:.3f} mm")
    return 0


def cmd_shape_prior(args: argparse.Namespace) -> int:
    from workbench.imaging.io import read_surface
    from workbench.outputs import check_output_file
    from workbench.segmentation.remesh import check_closed_surface, remesh
    from workbench.segmentation.shape_prior import build_prior

    check_output_file(args.out, "shape prior")
    # the source mesh exactly as SourceModel makes it (checked, then remeshed), so the checksums agree
    v, f = read_surface(args.source_surface)
    v, f = check_closed_surface(v, f, "source surface")
    if args.n_vertices and args.n_vertices != v.shape[0]:
        v, f = remesh(v, f, args.n_vertices, source="source surface")
    training = []
    for path in args.surfaces:
        tv, tf = read_surface(path)
        training.append(check_closed_surface(tv, tf, str(path)))
    images = None
    settings = None
    source_image = None
    if args.images is not None:
        from workbench.errors import InputError
        from workbench.imaging.io import read_volume
        from workbench.segmentation.appearance import profile_settings

        if len(args.images) != len(args.surfaces):
            raise InputError(f"{len(args.images)} --images for {len(args.surfaces)} --surfaces: give one image "
                             "per training surface, in the same order", "images")
        # the engine's own checks of the profile settings (feature, length, blur, spacing)
        ep = EngineParams(feature=args.feature, profile_length=args.profile_length, blur_sigma_mm=args.blur,
                          profile_spacing_mm=args.spacing)
        images = [read_volume(p) for p in args.images]
        source_image = read_volume(args.source_image) if args.source_image else None
        settings = profile_settings(ep, float(min(images[0].spacing)))
    elif args.source_image is not None:
        from workbench.errors import InputError

        raise InputError("--source-image joins the appearance model, which needs --images", "source-image")
    size_from = None
    if args.size_from is not None:
        from workbench.errors import InputError

        unknown = [p for p in args.size_from if p not in args.surfaces]
        if unknown:
            raise InputError(f"--size-from {unknown[0]} is not one of the --surfaces", "size-from")
        sized = set(args.size_from)
        size_from = [p in sized for p in args.surfaces]
    t0 = time.perf_counter()
    prior = build_prior(v, f, training, max_modes=args.max_modes, limit=args.limit, size_from=size_from,
                        progress=lambda i, n: print(f"  correspondence {i}/{n}", flush=True),
                        images=images, source_image=source_image, appearance=settings)
    out = prior.save(args.out)
    print(f"shape prior of {1 + len(training)} shapes on {v.shape[0]} vertices: {prior.modes.shape[0]} modes, "
          f"RMS vertex displacement of 1 SD per mode {', '.join(f'{s:.2f}' for s in prior.sdev / v.shape[0] ** 0.5)} "
          f"mm; training shapes' typical size {prior.size_factor:.3f} x the mean's (template prior_mean); "
          f"{time.perf_counter() - t0:.1f} s; wrote {out}")
    if prior.appearance is not None:
        ap = prior.appearance
        print(f"appearance model: mean of {ap.subjects} subjects' {ap.feature} profiles, L = {ap.length}, "
              f"{ap.spacing_mm:g} mm spacing, blur {ap.blur_sigma_mm:g} mm; {int(ap.valid.sum())} of "
              f"{ap.valid.size} vertices seen")
    return 0


def cmd_protocol(args: argparse.Namespace) -> int:
    from workbench.segmentation.protocol import report, run_protocol

    if args.report:
        res = report(args.out, args.figures)
        res["wall_seconds"] = float("nan")
    else:
        if not args.cohort:
            raise InputError("--cohort is required (unless --report)", "--cohort")
        res = run_protocol(args.cohort, args.out, workers=args.workers, quick=args.quick,
                           sweep=not args.no_sweep, budget=args.budget, figures_dir=args.figures,
                           sweep_pairs=args.sweep_pairs, curve=not args.no_curve, subjects=args.subjects,
                           prior=not args.no_prior, prior_scope=args.prior_scope,
                           scheduler=args.dask_scheduler, atlas=args.atlas, pairs_per_group=args.pairs_per_group,
                           structures=args.structures.split(","))
    wall = res.get("wall_seconds")
    took = f" in {wall:.0f} s" if isinstance(wall, (int, float)) and wall == wall else ""
    print(f"{res['runs']} runs ({res['failed']} failed){took}; tables in {res['out']}")
    tongue_table = bool(res["summary"]) or not res.get("structures_summary")
    if not res["summary"] and tongue_table:
        print("no completed main runs")
    if tongue_table:
        _print_tongue_table(res["summary"])
    if res.get("structures_summary"):
        print(f"{'structure':<9} {'method':<19} {'runs':>4}  {'Dice before (%)':>16}  {'MHD before (mm)':>16}  "
              f"{'Dice after (%)':>15}  {'MHD after (mm)':>15}")
        for r in res["structures_summary"]:
            print(f"{r['structure']:<9} {r['method']:<19} {r['runs']:>4}  {r['before_dice_mean']:7.2f} +- "
                  f"{r['before_dice_sd']:5.2f}  {r['before_mhd_mean']:7.2f} +- {r['before_mhd_sd']:5.2f}  "
                  f"{r['after_dice_mean']:6.2f} +- {r['after_dice_sd']:5.2f}  {r['after_mhd_mean']:6.2f} +- "
                  f"{r['after_mhd_sd']:5.2f}")
    for p in res["figures"]:
        print(f"figure: {p}")
    return 0


def _print_tongue_table(summary: list[dict[str, Any]]) -> None:
    print(f"{'group':<8} {'runs':>4}  {'Dice before (%)':>16}  {'MHD before (mm)':>16}  {'Dice after (%)':>15}  "
          f"{'MHD after (mm)':>15}  clicks")
    for r in summary:
        print(f"{r['group']:<8} {r['runs']:>4}  {r['before_dice_mean']:7.2f} +- {r['before_dice_sd']:4.2f}  "
              f"{r['before_mhd_mean']:7.2f} +- {r['before_mhd_sd']:4.2f}  {r['after_dice_mean']:6.2f} +- "
              f"{r['after_dice_sd']:4.2f}  {r['after_mhd_mean']:6.2f} +- {r['after_mhd_sd']:4.2f}  "
              f"{r['clicks_mean']:.1f}")


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("segment", help="deform a source surface onto a target image (headless)")
    p.add_argument("--source-image", default=None,
                   help="source volume (NIfTI, DICOM folder, NRRD, MHA); required for the tongue")
    p.add_argument("--source-surface", default=None, help="source surface (STL, PLY, OBJ), mm; required for the tongue")
    p.add_argument("--structure", choices=("tongue", "mandible", "hyoid", "airway"), default="tongue",
                   help="what to segment: the tongue from --source-image/--source-surface, or the mandible, "
                        "hyoid or airway from the generic model's template (no source needed; the "
                        "structure's own engine settings, workbench.segmentation.structures) [tongue]")
    p.add_argument("--target", required=True, help="target volume")
    p.add_argument("--out", required=True, help="output folder (surface, labels.nii.gz, session.json); written "
                   "whole or not at all, replacing a previous result only once the new one is complete")
    p.add_argument("--force", action="store_true",
                   help="replace --out even when it holds files `workbench segment` did not write")
    p.add_argument("--clicks", help='JSON list of gestures applied after registration (mm): [x, y, z] or '
                   '{"point": [x, y, z]} (a boundary point), {"from": [..], "to": [..]} (a drag), '
                   '{"outside": [..]} or {"inside": [..]}')
    p.add_argument("--ground-truth", help="label map or surface of the target, to print Dice and MHD")
    p.add_argument("--n-vertices", type=int, default=2502, help="remesh the source surface to this many vertices")
    p.add_argument("--preset", choices=("validated", "thesis"), default="validated",
                   help="settings: validated (chosen on the development cohort and reported on cohorts never "
                        "tuned on; the global start, the region measure) or thesis (the thesis' own values, "
                        "the template starting where the source surface lies) [validated]")
    p.add_argument("--init-iterations", type=int, default=None, help="[validated 60; thesis 150]")
    p.add_argument("--prealign", choices=("none", "translation", "rigid", "similarity", "global"), default=None,
                   help="coarse alignment before the initialisation mode: none (the surface starts where it lies "
                        "in the source image), translation (image correlation), rigid or similarity (mutual "
                        "information around the tongue; similarity adds a uniform scale), global (searches "
                        "rotations and positions over the whole target; no shared frame assumed) "
                        "[validated global; thesis none]")
    p.add_argument("--deform-iterations", type=int, default=None, help="[validated 150; thesis max-iterations]")
    p.add_argument("--click-iterations", type=int, default=100)
    p.add_argument("--surface-format", choices=["ply", "stl", "obj"], default="ply")
    p.add_argument("--prior", help="statistical shape prior (.npz from `workbench shape-prior`) built on this "
                                   "source; it acts with --prior-blend > 0")
    _add_engine_args(p)
    p.set_defaults(func=cmd_segment)

    p = subparsers.add_parser("shape-prior", help="build a statistical shape prior on a source surface from "
                                                  "other expert surfaces")
    p.add_argument("--source-surface", required=True, help="the source surface (STL, PLY, OBJ), mm")
    p.add_argument("--surfaces", nargs="+", required=True, help="training surfaces (other subjects' tongues)")
    p.add_argument("--n-vertices", type=int, default=2502, help="remesh the source as `workbench segment` does")
    p.add_argument("--max-modes", type=int, default=None, help="keep at most this many modes [all]")
    p.add_argument("--limit", type=float, default=2.5, help="mode coefficients are bounded to +-limit SD [2.5]")
    p.add_argument("--size-from", nargs="+", default=None,
                   help="the --surfaces (with the source) whose typical size the template takes, e.g. the "
                        "subject's own group when the modes come from several [all]")
    p.add_argument("--images", nargs="+", default=None,
                   help="the training subjects' images, one per --surfaces entry in the same order: adds an "
                        "appearance model (mean profiles; use it with the engine parameter appearance=model)")
    p.add_argument("--source-image", default=None, help="the source image, averaged into the appearance model too")
    p.add_argument("--profile-length", type=int, default=50, help="appearance profiles: samples L [50]")
    p.add_argument("--feature", default="gradient_magnitude", help="appearance profiles: feature [gradient_magnitude]")
    p.add_argument("--blur", type=float, default=1.0, help="appearance profiles: blur sigma, mm [1.0]")
    p.add_argument("--spacing", type=float, default=None,
                   help="appearance profiles: sample spacing, mm [the smallest voxel size of the first image; the "
                        "engine's default is the target's smallest voxel size]")
    p.add_argument("--out", required=True, help="output .npz")
    p.set_defaults(func=cmd_shape_prior)

    p = subparsers.add_parser("protocol", help="evaluation protocols on a cohort")
    sub = p.add_subparsers(dest="protocol", metavar="NAME", required=True)
    q = sub.add_parser("segmentation", help="thesis 3.2 study: within-group pairs, oracle clicks, sensitivity sweep")
    q.add_argument("--cohort", help="cohort folder with cohort.json")
    q.add_argument("--out", default="protocol-segmentation", help="output folder for tables and figures")
    q.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    q.add_argument("--quick", action="store_true", help="3 subjects per group and a short sweep")
    q.add_argument("--no-sweep", action="store_true", help="skip the sensitivity sweep")
    q.add_argument("--budget", type=int, default=10, help="oracle click budget per run")
    q.add_argument("--figures", default=None, help="folder for the PNG figures (default: --out)")
    q.add_argument("--sweep-pairs", type=int, default=8, help="source/target pairs per sweep value")
    q.add_argument("--subjects", type=int, default=None, help="use only the first N subjects of each group")
    q.add_argument("--report", action="store_true",
                   help="only write tables and figures from --out's runs.jsonl (e.g. of an interrupted run)")
    q.add_argument("--no-curve", action="store_true", help="measure only before and after the clicks (faster)")
    q.add_argument("--no-prior", action="store_true",
                   help="no statistical shape prior (by default each run's prior comes from the cohort's other "
                        "subjects, never the target)")
    q.add_argument("--prior-scope", choices=["cohort", "group"], default="cohort",
                   help="whose expert surfaces and images train each run's prior and appearance model: every "
                        "other subject of the cohort, with the template sized by the source's group (cohort), "
                        "or the group's other members only (group) [cohort]")
    q.add_argument("--dask-scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="run on this Dask cluster (its workers must see the cohort and --out under the same paths)")
    q.add_argument("--atlas", action="store_true",
                   help="also run the atlas baseline (SimpleITK affine + B-spline) on every main pair")
    q.add_argument("--pairs-per-group", type=int, default=None,
                   help="only this many pairs per group, covering the targets first (a subset run)")
    q.add_argument("--structures", default="tongue",
                   help="comma-separated structures to report Dice / MHD for: tongue (the pairs above), mandible, "
                        "hyoid, airway (one run per subject from the generic model's template; the airway also "
                        "by its threshold-plus-connectivity baseline) [tongue]")
    q.set_defaults(func=cmd_protocol)


def main(argv: list[str] | None = None) -> int:  # pragma: no cover - convenience
    parser = argparse.ArgumentParser(prog="workbench")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
