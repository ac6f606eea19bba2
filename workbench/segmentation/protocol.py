"""The evaluation protocol of thesis Section 3.2 on a cohort: within each group every subject is the
target with every other member as the source; Dice and MHD before interaction (automatic registration)
and after the simulated expert's clicks; a sensitivity sweep of cluster number, cluster radius, search
range and stiffness (alpha_e); CSV tables and PNG plots (after thesis Figs. 3.16-3.19).

:func:`run_one` is a pure top-level function ``params dict -> result dict`` (file paths in, numbers
out) so any executor can run it: a local process pool here, Dask elsewhere.
"""

from __future__ import annotations

import csv
import hashlib
import json
import logging
import os
import sys
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

from workbench.errors import InputError
from workbench.outputs import atomic_path
from workbench.segmentation.params import PRESET_PREALIGN, VALIDATED_ENGINE, preset_params
from workbench.types import StrPath

log = logging.getLogger(__name__)

#: engine parameters of the protocol: the validated preset (``workbench.segmentation.params.VALIDATED_ENGINE``)
PROTOCOL_ENGINE: dict[str, Any] = VALIDATED_ENGINE
#: how the protocol's runs are prealigned before the initialisation mode (see ``prealign`` in the engine):
#: the global start, which assumes no shared frame (chosen on the development cohort, seed 0, hard:
#: 6 pairs, Dice before clicks 89.4 % against 22.4 % with the earlier "similarity")
PROTOCOL_PREALIGN = PRESET_PREALIGN["validated"]
#: iteration caps of a protocol run: initialisation, deformation, and after each of the oracle's clicks
PROTOCOL_ITERATIONS: dict[str, int] = {"init_iterations": 60, "deform_iterations": 150, "iterations_per_click": 40}



def frozen_settings(prealign: str | None = None) -> dict[str, Any]:
    """Everything a protocol run's figures depend on besides the data: the engine settings, the
    prealignment, the iteration caps, the number of vertices and the oracle's version. Chosen on the
    development cohort (seed 0) only; figures on other cohorts are made with these as they are."""
    from workbench.segmentation.oracle import ORACLE_VERSION

    return {"engine": dict(sorted(PROTOCOL_ENGINE.items())),
            "prealign": PROTOCOL_PREALIGN if prealign is None else prealign,
            "iterations": dict(PROTOCOL_ITERATIONS), "n_vertices": 2502, "oracle_version": ORACLE_VERSION}


def settings_sha256(settings: dict[str, Any]) -> str:
    """SHA-256 of the canonical JSON of ``settings`` (sorted keys): the frozen settings' fingerprint."""
    return hashlib.sha256(json.dumps(settings, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


#: the development cohort's seed: settings are chosen on it; figures on it are development figures
DEVELOPMENT_SEED = 0

SWEEPS: dict[str, list[Any]] = {
    "clusters": [1, 50, 150, 300, 600],
    "radius_mm": [2.0, 4.0, 6.0, 10.0, 15.0],
    "search_range": [2, 3, 5, 8, 12],
    "alpha_e": [0.25, 0.5, 0.75, 1.0],  # beyond 1 the protocol's outlier rule refuses it (EngineParams)
    "prior_blend": [0.0, 0.25, 0.5, 0.75],
    "min_similarity": [0.2, 0.35, 0.5, 0.65, 0.8],
}
QUICK_SWEEPS: dict[str, list[Any]] = {
    "clusters": [1, 300],
    "radius_mm": [4.0, 10.0],
    "search_range": [3, 8],
    "alpha_e": [0.5, 1.0],
}


def protocol_params(prior: bool = True) -> Any:
    """EngineParams with the protocol's settings (``PROTOCOL_ENGINE``); ``prior=False`` for a source without
    a shape prior or appearance model (the source's own profiles and shape; the template stands in for the
    prior, ``prior_fallback``)."""
    return preset_params("validated", prior=prior)


# --- one run ---------------------------------------------------------------------------------------------
def _load_surface(path: str) -> tuple[np.ndarray, np.ndarray]:
    from workbench.imaging.io import read_surface

    v, f = read_surface(path)
    return np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)


def remeshed_source(surface: str, n_vertices: int, cache_dir: str | None) -> tuple[np.ndarray, np.ndarray]:
    """The source surface remeshed to ``n_vertices`` (cached as .npz in ``cache_dir`` by file checksum)."""
    from workbench.segmentation.remesh import remesh
    from workbench.sessions.checksums import file_sha256

    key = f"{file_sha256(surface)[:16]}_{n_vertices}"
    if cache_dir:
        p = Path(cache_dir) / f"{key}.npz"
        if p.is_file():
            z = np.load(p)
            return z["v"], z["f"]
    v, f = remesh(*_load_surface(surface), n_vertices, source=surface)
    if cache_dir:
        Path(cache_dir).mkdir(parents=True, exist_ok=True)
        with atomic_path(Path(cache_dir) / f"{key}.npz") as tmp:
            np.savez(tmp, v=v, f=f)
    return v, f


def run_one(params: dict[str, Any]) -> dict[str, Any]:
    """One registration: source -> target, automatic then with oracle clicks.

    params: {"source": {"id", "image", "surface"}, "target": {"id", "image", "labels", "surface"},
    "group", "engine": EngineParams fields, "n_vertices" (2502), "init_iterations",
    "deform_iterations", "iterations_per_click" (defaults: ``PROTOCOL_ITERATIONS``), "budget" (10), "cache_dir",
    "training" / "training_images" (the shape prior's surfaces and the appearance model's images, paths),
    "size_training" (the subset of "training" whose sizes, with the source's, set the template's size;
    default all),
    "session_out" (optional path of a session file to write), "tag" (free text)}.
    Returns the metrics before and after interaction, the clicks' Dice/MHD curve and timings.
    """
    from workbench.imaging.io import read_volume
    from workbench.segmentation import metrics as M
    from workbench.segmentation.appearance import profile_settings
    from workbench.segmentation.engine import SegmentationModel
    from workbench.segmentation.oracle import Oracle, run_oracle
    from workbench.segmentation.params import EngineParams
    from workbench.segmentation.prealign import prealign_method
    from workbench.segmentation.source import SourceModel

    t_start = time.perf_counter()
    src, tgt = params["source"], params["target"]
    n_vertices = int(params.get("n_vertices", 2502))
    sv, sf = remeshed_source(src["surface"], n_vertices, params.get("cache_dir"))
    source_image = read_volume(src["image"])
    target_image = read_volume(tgt["image"])
    labels = read_volume(tgt["labels"])
    tv, tf = _load_surface(tgt["surface"])
    values = {**PROTOCOL_ENGINE, **params.get("engine", {})}
    if not params.get("training_images") and "appearance" not in params.get("engine", {}):
        values["appearance"] = "source"  # no training images, no appearance model
    if not params.get("training") and "template" not in params.get("engine", {}):
        values["template"] = "source"  # no training shapes, no prior to start from
    engine = EngineParams.from_dict(values)
    origin = {"source_image": {"path": str(src["image"])}, "source_surface": {"path": str(src["surface"])},
              "target": {"path": str(tgt["image"])}}
    if params.get("session_out"):
        # remeshed from the file as a replay will do it, so the session's checksums refer to the file
        ov, of = _load_surface(src["surface"])
        source = SourceModel(source_image, ov, of, n_vertices, origin)
    else:
        source = SourceModel(source_image, sv, sf, None, origin)
    t_prior = 0.0
    if params.get("training"):
        t_p = time.perf_counter()
        images: list[str] | None = None
        settings = None
        if engine.appearance == "model" and params.get("training_images"):
            images = list(params["training_images"])
            settings = profile_settings(engine, float(np.min(target_image.spacing)))
        size_from = None
        if params.get("size_training") is not None:
            sized = set(params["size_training"])
            size_from = [p in sized for p in params["training"]]
        source.prior = _cached_prior(source, [_load_surface(p) for p in params["training"]], params, images,
                                     settings, size_from)
        source.check_prior(source.prior)
        t_prior = time.perf_counter() - t_p
        if params.get("session_out"):
            ppath = Path(params["session_out"]).with_suffix(".prior.npz")
            source.prior.save(ppath)
            origin["prior"] = {"path": ppath.name}
    model = SegmentationModel(source, target_image, engine, inputs=origin)

    def measure() -> dict[str, float]:
        x = model.vertices
        lab = M.rasterize(x, model.faces, labels)
        ab, ba = M.surface_distances(x, tv, model.faces, tf)
        return {"dice": 100.0 * M.dice(lab, labels), "mhd": float(max(ab.mean(), ba.mean())),
                "hd95": float(max(np.percentile(ab, 95), np.percentile(ba, 95))),
                "msd": float(np.concatenate([ab, ba]).mean())}

    initial = measure()
    t0 = time.perf_counter()
    method = prealign_method(params.get("prealign", PROTOCOL_PREALIGN))
    if method is not None:
        model.apply("prealign", method=method)
    model.set_mode("init")
    n_init = model.converge(max_iterations=int(params.get("init_iterations", PROTOCOL_ITERATIONS["init_iterations"])))
    model.set_mode("deform")
    n_def = model.converge(max_iterations=int(params.get("deform_iterations", PROTOCOL_ITERATIONS["deform_iterations"])))
    t_auto = time.perf_counter() - t0
    before = measure()
    curve = [before]
    budget = int(params.get("budget", 10))
    clicks: list[Any] = []
    if budget > 0:
        oracle = Oracle(tv, tf, target_image, budget=budget)
        clicks = run_oracle(model, oracle, int(params.get("iterations_per_click", PROTOCOL_ITERATIONS["iterations_per_click"])),
                            after_click=lambda m, c: curve.append(measure()) if params.get("curve", True) else None)
        if not params.get("curve", True) and clicks:
            curve.append(measure())
    after = curve[-1]
    if params.get("session_out"):
        model.save_session(params["session_out"])
    out: dict[str, Any] = {
        "tag": params.get("tag", "main"), "group": params.get("group", ""),
        "source": src.get("id", ""), "target": tgt.get("id", ""),
        "initial_dice": initial["dice"], "initial_mhd": initial["mhd"],
        "before_dice": before["dice"], "before_mhd": before["mhd"], "before_hd95": before["hd95"],
        "before_msd": before["msd"],
        "after_dice": after["dice"], "after_mhd": after["mhd"], "after_hd95": after["hd95"], "after_msd": after["msd"],
        "clicks": len(clicks), "init_iterations": n_init, "deform_iterations": n_def,
        "iterations": model.iteration, "auto_seconds": t_auto, "total_seconds": time.perf_counter() - t_start,
        "prior_shapes": 1 + len(params.get("training", [])) if params.get("training") else 0,
        "prior_seconds": t_prior,
        "curve_dice": [c["dice"] for c in curve], "curve_mhd": [c["mhd"] for c in curve],
    }
    for k, v in params.get("engine", {}).items():
        out[f"param_{k}"] = v
    return out


def run_atlas(params: dict[str, Any]) -> dict[str, Any]:
    """The baseline of a pair: the source image registered to the target by SimpleITK (affine, then
    B-spline; :func:`~workbench.imaging.phantom.atlas.register_labels`) and the source's label warped.

    params: as :func:`run_one` plus "source"/"labels" (the source's label map) and optional "atlas":
    keyword arguments of ``register_labels``. Returns the run's row with the warped label's Dice and
    MHD (its marching-cubes surface against the target's) as the "before" and "after" figures."""
    from skimage.measure import marching_cubes

    from workbench.imaging.io import read_volume
    from workbench.imaging.phantom.atlas import register_labels
    from workbench.segmentation import metrics as M

    t0 = time.perf_counter()
    src, tgt = params["source"], params["target"]
    target_labels = read_volume(tgt["labels"])
    res = register_labels(read_volume(src["image"]), read_volume(src["labels"]), read_volume(tgt["image"]),
                          target_labels, **params.get("atlas", {}))
    t_auto = time.perf_counter() - t0
    mask = (np.asarray(res.warped_labels.data) > 0).astype(np.float32)
    tv, tf = _load_surface(tgt["surface"])
    if mask.any():
        verts, faces, _, _ = marching_cubes(np.pad(mask, 1), 0.5)
        wv = res.warped_labels.voxel_to_world(verts - 1.0)
        ab, ba = M.surface_distances(wv, tv, faces[:, ::-1].astype(np.int64), tf)
        mhd = float(max(ab.mean(), ba.mean()))
        hd95 = float(max(np.percentile(ab, 95), np.percentile(ba, 95)))
    else:
        mhd = hd95 = float("inf")
    dice = 100.0 * res.dice
    return {"tag": params.get("tag", "atlas"), "group": params.get("group", ""), "source": src.get("id", ""),
            "target": tgt.get("id", ""), "initial_dice": 100.0 * res.identity_dice, "initial_mhd": float("nan"),
            "before_dice": dice, "before_mhd": mhd, "before_hd95": hd95, "after_dice": dice, "after_mhd": mhd,
            "after_hd95": hd95, "affine_dice": 100.0 * res.affine_dice, "clicks": 0, "auto_seconds": t_auto,
            "total_seconds": time.perf_counter() - t0, "curve_dice": [dice], "curve_mhd": [mhd]}


def _file_stamp(path: str) -> list[Any]:
    st = Path(path).stat()
    return [str(Path(path).resolve()), st.st_size, st.st_mtime_ns]


def _cached_prior(source: Any, training: list[tuple[np.ndarray, np.ndarray]], params: dict[str, Any],
                  images: list[str] | None, settings: dict[str, Any] | None,
                  size_from: list[bool] | None = None) -> Any:
    """The run's shape prior (correspondences cached in ``cache_dir``); with training ``images`` and
    profile ``settings`` also its appearance model, kept in ``cache_dir`` under a key of the source mesh's
    and image's checksums, the training images' files (path, size, modification time) and the settings
    (sweep runs share it; a regenerated cohort gets a new one)."""
    from workbench.imaging.io import read_volume
    from workbench.segmentation.appearance import AppearanceModel
    from workbench.segmentation.shape_prior import ShapePrior, build_prior
    from workbench.sessions.checksums import array_sha256

    cache = params.get("cache_dir")
    if images is None or settings is None:
        return build_prior(source.vertices, source.faces, training, cache_dir=cache, size_from=size_from)
    key = hashlib.sha256(json.dumps([array_sha256(source.vertices, source.faces), source.image_sha256,
                                     [_file_stamp(p) for p in images], settings],
                                    sort_keys=True).encode()).hexdigest()[:24]
    path = Path(cache) / f"appearance_{key}.npz" if cache else None
    if path is not None and path.is_file():
        with np.load(path) as z:
            model = AppearanceModel(z["profiles"], z["valid"], settings["feature"], settings["blur_sigma_mm"],
                                    settings["length"], settings["spacing_mm"], int(z["subjects"]))
        prior = build_prior(source.vertices, source.faces, training, cache_dir=cache, size_from=size_from)
        return ShapePrior(prior.mean, prior.modes, prior.sdev, prior.limit, prior.source_sha256, model,
                          prior.size_factor)
    prior = build_prior(source.vertices, source.faces, training, cache_dir=cache, size_from=size_from,
                        images=[read_volume(p) for p in images], source_image=source.image, appearance=settings)
    if path is not None and prior.appearance is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp:
            np.savez(tmp, profiles=prior.appearance.profiles, valid=prior.appearance.valid,
                     subjects=np.array(prior.appearance.subjects))
    return prior


# --- planning ----------------------------------------------------------------------------------------------
def _training(members: list[dict[str, Any]], source: dict[str, Any], target: dict[str, Any],
              what: str = "surface") -> list[str]:
    """Surfaces (or with ``what="image"`` their images) for a run's shape prior and appearance model: the
    ``members`` except the source (which joins by itself) and the target (the run's unknown)."""
    return [m[what] for m in members if m["id"] not in (source["id"], target["id"])]


PRIOR_SCOPES = ("cohort", "group")


def _prior_fields(scope: str, everyone: list[dict[str, Any]], group: list[dict[str, Any]],
                  source: dict[str, Any], target: dict[str, Any]) -> dict[str, Any]:
    """A task's training sets. ``scope="group"``: the prior and the appearance model learn from the
    group's other members. ``scope="cohort"``: from every other subject of the cohort (both groups),
    with the template's size taken from the source's group (``size_training``): the groups differ in
    size, not in the way their shapes vary. Never the target."""
    pool = everyone if scope == "cohort" else group
    fields: dict[str, Any] = {"training": _training(pool, source, target),
                              "training_images": _training(pool, source, target, "image")}
    if scope == "cohort":
        fields["size_training"] = _training(group, source, target)
    return fields


def _entries(cohort_dir: StrPath) -> list[dict[str, Any]]:
    from workbench.imaging.phantom import load_cohort

    return [{"id": e.id, "group": e.group, "image": str(e.image), "labels": str(e.labels),
             "surface": str(e.surface)} for e in load_cohort(cohort_dir)]


def plan(cohort_dir: StrPath, quick: bool = False, cache_dir: str | None = None,
         sweep: bool = True, budget: int = 10, sweep_pairs: int = 8, curve: bool = True,
         subjects: int | None = None, prior: bool = True, prior_scope: str = "cohort",
         prealign: str | None = None, atlas: bool = False, pairs_per_group: int | None = None,
         atlas_options: dict[str, Any] | None = None) -> list[dict[str, Any]]:
    """The protocol's runs: main (every within-group ordered pair, with oracle) and the sweep (a subset
    of pairs, automatic registration only, one parameter varied at a time).

    prior: each run gets a statistical shape prior from the other subjects' expert surfaces (never the
    target's: leave-target-out), see :mod:`~workbench.segmentation.shape_prior`, and an appearance
    model from their images (:mod:`~workbench.segmentation.appearance`). prior_scope: "cohort" (every
    other subject of the cohort; the template sized by the source's group) or "group" (the group's other
    members only); see :func:`_prior_fields`. prealign: the runs' prealignment (default
    ``PROTOCOL_PREALIGN``). atlas: one baseline row (tag "atlas", :func:`run_atlas` with
    ``atlas_options``) per main pair. pairs_per_group: only the first this many pairs of each group (in
    an order that cycles through the targets, so a subset covers as many targets as it can)."""
    if prior_scope not in PRIOR_SCOPES:
        raise InputError(f"prior scope must be one of {', '.join(PRIOR_SCOPES)} (got {prior_scope!r})",
                         "prior_scope")
    entries = _entries(cohort_dir)
    groups: dict[str, list[dict[str, Any]]] = {}
    for e in entries:
        groups.setdefault(e["group"], []).append(e)
    if quick:
        subjects = min(subjects or 3, 3)
    if subjects:
        groups = {g: members[:subjects] for g, members in groups.items()}
    everyone = [m for g in sorted(groups) for m in groups[g]]

    def training(g: str, s: dict[str, Any], t: dict[str, Any]) -> dict[str, Any]:
        if not prior:
            return {"training": [], "training_images": []}
        return _prior_fields(prior_scope, everyone, groups[g], s, t)
    tasks: list[dict[str, Any]] = []
    pairs: list[tuple[str, dict[str, Any], dict[str, Any]]] = []
    for g, members in sorted(groups.items()):
        group_pairs = [(g, s, t) for t in members for s in members if s["id"] != t["id"]]
        if pairs_per_group is not None:
            # source offset k = 1, 2, ... in turn for every target: a prefix covers every target
            n = len(members)
            group_pairs = [(g, members[(i + k) % n], members[i]) for k in range(1, n) for i in range(n)]
            group_pairs = group_pairs[:pairs_per_group]
        pairs.extend(group_pairs)
    # interleave the groups so that a partial run covers both
    by_group: dict[str, list[tuple[str, dict[str, Any], dict[str, Any]]]] = {}
    for item in pairs:
        by_group.setdefault(item[0], []).append(item)
    longest = max((len(v) for v in by_group.values()), default=0)
    for i in range(longest):
        for g in sorted(by_group):
            if i < len(by_group[g]):
                _, s, t = by_group[g][i]
                tasks.append({"tag": "main", "group": g, "source": s, "target": t, "budget": budget,
                              "cache_dir": cache_dir, "curve": curve, **training(g, s, t),
                              **({"prealign": prealign} if prealign is not None else {})})
                if atlas:
                    tasks.append({"tag": "atlas", "group": g, "source": s, "target": t,
                                  "atlas": dict(atlas_options or {})})
    if sweep:
        k = 4 if quick else sweep_pairs
        sub = pairs[:: max(1, len(pairs) // k)][:k]
        for name, values in (QUICK_SWEEPS if quick else SWEEPS).items():
            for value in values:
                for g, s, t in sub:
                    tasks.append({"tag": f"sweep:{name}", "group": g, "source": s, "target": t, "budget": 0,
                                  "engine": {name: value}, "cache_dir": cache_dir, **training(g, s, t),
                                  **({"prealign": prealign} if prealign is not None else {})})
    return tasks


# --- running -------------------------------------------------------------------------------------------------
def _progress(done: int, total: int, start: float, stream: Any = sys.stderr) -> None:
    width = 30
    frac = done / max(total, 1)
    el = time.perf_counter() - start
    eta = el / done * (total - done) if done else 0.0
    bar = "#" * int(width * frac) + "-" * (width - int(width * frac))
    stream.write(f"\r[{bar}] {done}/{total} runs  {el:6.0f} s elapsed, ~{eta:5.0f} s left")
    if done == total:
        stream.write("\n")
    stream.flush()


def task_key(task: dict[str, Any]) -> str:
    """Identity of a task for resuming an interrupted protocol: tag, pair, the engine settings it runs
    with (``PROTOCOL_ENGINE`` and the task's overrides; without clicks the springs' settings, which then
    have no effect, are left out), budget, training sets and the oracle's version."""
    engine = {**PROTOCOL_ENGINE, **task.get("engine", {})}
    if not task.get("budget"):
        engine = {k: v for k, v in engine.items() if not k.startswith("spring_")}
    key: list[Any] = [task.get("tag"), task["source"].get("id"), task["target"].get("id"),
                      engine, task.get("budget")]
    if task.get("tag") == "atlas":
        return json.dumps(["atlas", task["source"].get("id"), task["target"].get("id"), task.get("atlas", {})],
                          sort_keys=True)
    prealign = task.get("prealign", PROTOCOL_PREALIGN)
    if prealign != "similarity":  # the keys of journals written before the prealignment was a choice stay
        key.append({"prealign": prealign})
    if task.get("training"):
        key.append({"prior": sorted(task["training"])})
    if task.get("training_images"):
        key.append({"appearance": sorted(task["training_images"])})
    if task.get("size_training") is not None:
        key.append({"size": sorted(task["size_training"])})
    if task.get("budget"):
        from workbench.segmentation.oracle import ORACLE_VERSION

        key.append({"oracle": ORACLE_VERSION, **{k: task.get(k, v) for k, v in PROTOCOL_ITERATIONS.items()}})
    return json.dumps(key, sort_keys=True)


def execute(tasks: list[dict[str, Any]], workers: int | None = None,
            progress: Callable[[int, int, float], None] | None = _progress,
            journal: StrPath | None = None, scheduler: str | None = None) -> list[dict[str, Any]]:
    """Runs ``tasks`` with :func:`run_one` over a process pool (``workers`` = cores by default), or with
    ``scheduler`` (a Dask scheduler's address, "tcp://HOST:PORT") on that cluster's workers, which must
    see the task's files under the same paths and have the workbench installed.

    journal: a JSON-lines file; each finished run is appended (flushed) as it completes, and runs already
    in it are not run again (resume after an interruption). Results come back in task order.
    """
    workers = workers or os.cpu_count() or 1
    start = time.perf_counter()
    done: dict[str, dict[str, Any]] = {}
    jpath = Path(journal) if journal else None
    if jpath is not None and jpath.is_file():
        for line in jpath.read_text().splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue
            if "error" not in rec.get("result", {"error": 1}):
                done[rec["key"]] = rec["result"]
    todo = [t for t in tasks if task_key(t) not in done]
    fh = open(jpath, "a") if jpath is not None else None  # noqa: SIM115 - appended as runs finish

    def finish(task: dict[str, Any], result: dict[str, Any], n: int) -> None:
        done[task_key(task)] = result
        if fh is not None:
            fh.write(json.dumps({"key": task_key(task), "result": result}) + "\n")
            fh.flush()
        if progress:
            progress(n, len(todo), start)

    try:
        if scheduler:
            from distributed import Client

            with Client(scheduler, set_as_default=False) as client:
                # all submitted at once (the cluster runs them in parallel); collected in task order
                dfuts = [client.submit(_safe_run, t, pure=False, key=f"protocol-run-{i}-{os.getpid()}-{time.time_ns()}")
                         for i, t in enumerate(todo)]
                for n, (t, dfut) in enumerate(zip(todo, dfuts), 1):
                    finish(t, dfut.result(), n)
        elif workers == 1:
            for i, t in enumerate(todo):
                finish(t, _safe_run(t), i + 1)
        else:
            with ProcessPoolExecutor(max_workers=workers) as ex:
                futs = {ex.submit(_safe_run, t): t for t in todo}
                for n, fut in enumerate(as_completed(futs), 1):
                    finish(futs[fut], fut.result(), n)
    finally:
        if fh is not None:
            fh.close()
    return [done[task_key(t)] for t in tasks if task_key(t) in done]


def _safe_run(task: dict[str, Any]) -> dict[str, Any]:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        if str(task.get("tag", "")).startswith(STRUCTURE_TAG_PREFIXES):
            return run_structure(task)
        return run_atlas(task) if task.get("tag") == "atlas" else run_one(task)
    except Exception as exc:  # one failed run is reported in the table, it does not stop the protocol
        log.exception("run failed")
        return {"tag": task.get("tag"), "group": task.get("group"), "source": task["source"].get("id"),
                "target": task["target"].get("id"), "error": f"{type(exc).__name__}: {exc}"}


def prepare_cache(tasks: list[dict[str, Any]], workers: int | None, n_vertices: int = 2502,
                  scheduler: str | None = None) -> None:
    """Remeshes each distinct source surface once (in parallel; with ``scheduler`` on that Dask
    cluster) before the runs."""
    tasks = [t for t in tasks if t.get("tag") != "atlas" and "surface" in t.get("source", {})]
    surfaces = sorted({t["source"]["surface"] for t in tasks})
    cache = tasks[0].get("cache_dir") if tasks else None
    if not cache:
        return
    if scheduler:
        from distributed import Client

        with Client(scheduler, set_as_default=False) as client:
            ok = client.gather(client.map(_try_remesh, surfaces, [n_vertices] * len(surfaces),
                                          [cache] * len(surfaces), pure=False))
            bad = {s for s, good in zip(surfaces, ok) if not good}
            tasks = [t for t in tasks if t["source"]["surface"] not in bad]
            pairs = sorted({(t["source"]["surface"], p) for t in tasks for p in t.get("training", [])})
            if pairs:
                client.gather(client.map(_correspondence, [a for a, _ in pairs], [b for _, b in pairs],
                                         [n_vertices] * len(pairs), [cache] * len(pairs), pure=False))
        return
    with ProcessPoolExecutor(max_workers=workers or os.cpu_count() or 1) as ex:
        ok = list(ex.map(_try_remesh, surfaces, [n_vertices] * len(surfaces), [cache] * len(surfaces)))
        bad = {s for s, good in zip(surfaces, ok) if not good}
        tasks = [t for t in tasks if t["source"]["surface"] not in bad]
        pairs = sorted({(t["source"]["surface"], p) for t in tasks for p in t.get("training", [])})
        if pairs:
            list(ex.map(_correspondence, [a for a, _ in pairs], [b for _, b in pairs], [n_vertices] * len(pairs),
                        [cache] * len(pairs)))


def _try_remesh(surface: str, n_vertices: int, cache_dir: str) -> bool:
    """Caches the remeshed surface; False when it cannot be remeshed (its runs then report the error)."""
    try:
        remeshed_source(surface, n_vertices, cache_dir)
    except Exception:
        log.warning("cannot remesh %s; its runs will fail", surface, exc_info=True)
        return False
    return True


def _correspondence(source_surface: str, training_surface: str, n_vertices: int, cache_dir: str) -> None:
    """Caches the remeshed source's correspondence with one training surface (for the runs' priors)."""
    from workbench.segmentation.remesh import check_closed_surface
    from workbench.segmentation.shape_prior import cached_correspondence

    v, f = check_closed_surface(*remeshed_source(source_surface, n_vertices, cache_dir), "source surface")
    cached_correspondence(v, f, *_load_surface(training_surface), cache_dir=cache_dir)


# --- tables and plots -------------------------------------------------------------------------------------------
SCALARS = ["tag", "group", "source", "target", "initial_dice", "initial_mhd", "before_dice", "before_mhd",
           "before_hd95", "before_msd", "after_dice", "after_mhd", "after_hd95", "after_msd", "clicks",
           "init_iterations", "deform_iterations", "iterations", "auto_seconds", "total_seconds", "error"]


def write_csv(rows: Iterable[dict[str, Any]], path: Path, columns: list[str]) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.4f}" if isinstance(v, float) else v) for k, v in r.items() if k in columns})


def target_standard_error(runs: list[dict[str, Any]], key: str) -> tuple[float, int]:
    """Standard error of the mean of ``key`` over targets, and the number of targets: each target's runs
    (which share it, so they are not independent) are averaged first; SE = SD of the per-target means /
    sqrt(targets). NaN with fewer than two targets."""
    by_target: dict[str, list[float]] = {}
    for r in runs:
        by_target.setdefault(str(r["target"]), []).append(float(r[key]))
    means = np.array([np.mean(v) for v in by_target.values()])
    if len(means) < 2:
        return float("nan"), len(means)
    return float(means.std(ddof=1) / np.sqrt(len(means))), len(means)


def summarise(results: list[dict[str, Any]], tag: str = "main") -> list[dict[str, Any]]:
    """Mean and SD over runs of Dice (%) and MHD (mm) before and after interaction, per group and
    overall, with the standard error over targets (``*_se``, :func:`target_standard_error`)."""
    main = [r for r in results if r.get("tag") == tag and "error" not in r]
    rows = []
    for g in sorted({r["group"] for r in main}) + ["all"]:
        rs = [r for r in main if g in ("all", r["group"])]
        if not rs:
            continue
        row: dict[str, Any] = {"group": g, "runs": len(rs), "targets": len({r["target"] for r in rs})}
        for key in ("before_dice", "before_mhd", "after_dice", "after_mhd", "before_hd95", "after_hd95"):
            vals = np.array([r[key] for r in rs], dtype=float)
            row[f"{key}_mean"] = float(vals.mean())
            row[f"{key}_sd"] = float(vals.std(ddof=1)) if len(vals) > 1 else 0.0
            row[f"{key}_se"] = target_standard_error(rs, key)[0]
        row["clicks_mean"] = float(np.mean([r["clicks"] for r in rs]))
        row["auto_seconds_median"] = float(np.median([r["auto_seconds"] for r in rs]))
        rows.append(row)
    return rows


def sweep_summary(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    rows = []
    for r in results:
        if not str(r.get("tag", "")).startswith("sweep:") or "error" in r:
            continue
        name = r["tag"].split(":", 1)[1]
        rows.append((name, r.get(f"param_{name}"), r["before_dice"], r["before_mhd"]))
    out = []
    for name, value in sorted({(n, v) for n, v, _, _ in rows}, key=lambda t: (t[0], float(t[1] or 0))):
        d = np.array([x[2] for x in rows if x[0] == name and x[1] == value])
        m = np.array([x[3] for x in rows if x[0] == name and x[1] == value])
        out.append({"parameter": name, "value": value, "runs": len(d), "dice_mean": float(d.mean()),
                    "dice_sd": float(d.std(ddof=1)) if len(d) > 1 else 0.0, "mhd_mean": float(m.mean()),
                    "mhd_sd": float(m.std(ddof=1)) if len(m) > 1 else 0.0})
    return out


def plot_results(results: list[dict[str, Any]], out: Path) -> list[Path]:
    """PNG figures: Dice and MHD before/after per group (Figs. 3.16-3.17), the click curve, the sweep
    (Figs. 3.18-3.19). Returns the written paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)

    written: list[Path] = []
    main = [r for r in results if r.get("tag") == "main" and "error" not in r]
    groups = sorted({r["group"] for r in main})
    if main:
        fig, axes = plt.subplots(1, 2, figsize=(8, 3.4))
        for ax, key, label in ((axes[0], "dice", "Dice (%)"), (axes[1], "mhd", "MHD (mm)")):
            data, names = [], []
            for g in groups:
                for stage in ("before", "after"):
                    data.append([r[f"{stage}_{key}"] for r in main if r["group"] == g])
                    names.append(f"{g}\n{stage}")
            ax.boxplot(data, tick_labels=names)
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
        axes[0].set_title("Dice before / after oracle clicks")
        axes[1].set_title("Modified Hausdorff distance")
        fig.tight_layout()
        p = out / "dice_mhd_by_group.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        written.append(p)
    if main and max(len(r["curve_dice"]) for r in main) > 2:
        fig, axes = plt.subplots(1, 2, figsize=(8, 3.2))
        for g in groups:
            curves = [r["curve_dice"] for r in main if r["group"] == g]
            mcurves = [r["curve_mhd"] for r in main if r["group"] == g]
            n = max(len(c) for c in curves)
            pad = np.array([c + [c[-1]] * (n - len(c)) for c in curves])
            mpad = np.array([c + [c[-1]] * (n - len(c)) for c in mcurves])
            axes[0].errorbar(np.arange(n), pad.mean(0), pad.std(0), label=g, capsize=2)
            axes[1].errorbar(np.arange(n), mpad.mean(0), mpad.std(0), label=g, capsize=2)
        axes[0].set_xlabel("oracle clicks")
        axes[0].set_ylabel("Dice (%)")
        axes[1].set_xlabel("oracle clicks")
        axes[1].set_ylabel("MHD (mm)")
        axes[0].legend()
        for ax in axes:
            ax.grid(alpha=0.3)
        fig.tight_layout()
        p = out / "clicks_curve.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        written.append(p)
    sw = sweep_summary(results)
    if sw:
        names = sorted({r["parameter"] for r in sw})
        fig, axes = plt.subplots(2, len(names), figsize=(3.0 * len(names), 5.0), squeeze=False)
        for j, name in enumerate(names):
            rows = [r for r in sw if r["parameter"] == name]
            xs = [float(r["value"]) for r in rows]
            axes[0, j].errorbar(xs, [r["dice_mean"] for r in rows], [r["dice_sd"] for r in rows], marker="o", capsize=2)
            axes[1, j].errorbar(xs, [r["mhd_mean"] for r in rows], [r["mhd_sd"] for r in rows], marker="o", capsize=2,
                                color="C1")
            axes[0, j].set_title(name)
            axes[1, j].set_xlabel(name)
            for ax in axes[:, j]:
                ax.grid(alpha=0.3)
        axes[0, 0].set_ylabel("Dice (%)")
        axes[1, 0].set_ylabel("MHD (mm)")
        fig.suptitle("Sensitivity (automatic registration, no clicks)")
        fig.tight_layout()
        p = out / "sensitivity.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        written.append(p)
    return written


def report(out_dir: StrPath, figures_dir: StrPath | None = None) -> dict[str, Any]:
    """Tables and figures from the journal of a (possibly interrupted) protocol run in ``out_dir``."""
    out = Path(out_dir)
    results = []
    for line in (out / "runs.jsonl").read_text().splitlines():
        try:
            results.append(json.loads(line)["result"])
        except (json.JSONDecodeError, KeyError):
            continue
    write_csv(results, out / "runs.csv", SCALARS + [f"param_{k}" for k in SWEEPS])
    summary = summarise(results)
    if summary:
        write_csv(summary, out / "summary.csv", list(summary[0].keys()))
    baseline = summarise(results, "atlas")
    if baseline:
        write_csv(baseline, out / "atlas_summary.csv", list(baseline[0].keys()))
    sw = sweep_summary(results)
    if sw:
        write_csv(sw, out / "sweep.csv", list(sw[0].keys()))
    per_structure = structures_summary(results)
    if any(str(r.get("tag", "")).startswith(STRUCTURE_TAG_PREFIXES) for r in results):
        write_csv(per_structure, out / "structures_summary.csv", list(per_structure[0].keys()))
    else:
        per_structure = []
    figs = plot_results(results, Path(figures_dir) if figures_dir else out)
    return {"summary": summary, "atlas_summary": baseline, "sweep": sw, "figures": [str(p) for p in figs],
            "runs": len(results), "failed": sum("error" in r for r in results), "out": str(out),
            "structures_summary": per_structure}


def replot(results_json: StrPath, figures_dir: StrPath) -> list[Path]:
    """Redraws the figures from a protocol's results.json."""
    doc = json.loads(Path(results_json).read_text())
    out = Path(figures_dir)
    out.mkdir(parents=True, exist_ok=True)
    return plot_results(doc["runs"], out)


def run_protocol(cohort_dir: StrPath, out_dir: StrPath, workers: int | None = None, quick: bool = False,
                 sweep: bool = True, budget: int = 10, figures_dir: StrPath | None = None,
                 sweep_pairs: int = 8, curve: bool = True, subjects: int | None = None,
                 progress: Callable[[int, int, float], None] | None = _progress, prior: bool = True,
                 prior_scope: str = "cohort", scheduler: str | None = None, prealign: str | None = None,
                 atlas: bool = False, pairs_per_group: int | None = None,
                 atlas_options: dict[str, Any] | None = None,
                 structures: Iterable[str] = ("tongue",)) -> dict[str, Any]:
    """Plans, runs and reports the protocol; writes runs.csv, summary.csv (and atlas_summary.csv with
    ``atlas``), sweep.csv, results.json and PNGs. structures: which structures to report (default the
    tongue alone, the protocol as it was); the mandible, the hyoid and the airway add one run per subject
    each (:func:`plan_structures`), the airway its threshold baseline too, tabled per structure in
    structures_summary.csv (:func:`structures_summary`). scheduler: a Dask scheduler's address to run on (see
    :func:`execute`); prealign, atlas, pairs_per_group, atlas_options: see :func:`plan`.

    results.json records the frozen settings (:func:`frozen_settings`) with their SHA-256 and the
    cohort (seed, generator options); ``split`` is "development" on the development cohort (seed
    ``DEVELOPMENT_SEED``, where the settings were chosen) and "report" elsewhere."""
    cohort = Path(cohort_dir)
    if not (cohort / "cohort.json").is_file():
        raise InputError("no cohort.json in this folder (make one with `workbench phantom`)", cohort)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cache = str(out / "cache")
    names = check_structures(structures)
    tasks = plan(cohort, quick=quick, cache_dir=cache, sweep=sweep, budget=budget, sweep_pairs=sweep_pairs,
                 curve=curve, subjects=subjects, prior=prior, prior_scope=prior_scope, prealign=prealign,
                 atlas=atlas, pairs_per_group=pairs_per_group, atlas_options=atlas_options) if "tongue" in names else []
    tasks += plan_structures(cohort, names, budget=budget, subjects=3 if quick else subjects, curve=curve)
    t0 = time.perf_counter()
    prepare_cache(tasks, workers, scheduler=scheduler)
    results = execute(tasks, workers, progress, journal=out / "runs.jsonl", scheduler=scheduler)
    wall = time.perf_counter() - t0
    write_csv(results, out / "runs.csv", SCALARS + [f"param_{k}" for k in SWEEPS])
    summary = summarise(results)
    if summary:
        write_csv(summary, out / "summary.csv", list(summary[0].keys()))
    baseline = summarise(results, "atlas")
    if baseline:
        write_csv(baseline, out / "atlas_summary.csv", list(baseline[0].keys()))
    sw = sweep_summary(results)
    if sw:
        write_csv(sw, out / "sweep.csv", list(sw[0].keys()))
    per_structure = structures_summary(results) if names != ["tongue"] else []
    if per_structure:
        write_csv(per_structure, out / "structures_summary.csv", list(per_structure[0].keys()))
    settings = frozen_settings(prealign)
    if names != ["tongue"]:
        from workbench.segmentation.structures import frozen_structure_settings

        settings["structures"] = frozen_structure_settings(names)
    meta = json.loads((cohort / "cohort.json").read_text())
    seed = meta.get("seed")
    (out / "results.json").write_text(json.dumps({
        "settings": settings, "settings_sha256": settings_sha256(settings),
        "cohort": {"path": str(cohort.resolve()), "seed": seed, "generator": meta.get("generator", {}),
                   "subjects": len(meta.get("subjects", []))},
        "split": "development" if seed == DEVELOPMENT_SEED else "report",
        "runs": results, "summary": summary, "atlas_summary": baseline, "sweep": sw,
        **({"structures_summary": per_structure} if per_structure else {}),
        "wall_seconds": wall}, indent=1))
    figs = plot_results(results, Path(figures_dir) if figures_dir else out)
    failed = [r for r in results if "error" in r]
    return {"summary": summary, "atlas_summary": baseline, "sweep": sw, "figures": [str(p) for p in figs],
            "runs": len(results), "failed": len(failed), "wall_seconds": wall, "out": str(out),
            "settings_sha256": settings_sha256(settings), "structures_summary": per_structure,
            "split": "development" if seed == DEVELOPMENT_SEED else "report"}


# --- other structures: the mandible, the hyoid and the airway ---------------------------------------------
#: the tags of the structure runs: "structure:NAME" (the engine from the generic template) and
#: "baseline:airway" (threshold plus connectivity)
STRUCTURE_TAG_PREFIXES = ("structure:", "baseline:")


def check_structures(structures: Iterable[str] | str) -> list[str]:
    """The structure names of a ``--structures`` value ("tongue,mandible" or a list), checked, in the
    order of :data:`~workbench.segmentation.structures.STRUCTURE_NAMES`."""
    from workbench.segmentation.structures import STRUCTURE_NAMES

    items = structures.split(",") if isinstance(structures, str) else list(structures)
    names = [str(n).strip() for n in items if str(n).strip()]
    bad = [n for n in names if n not in STRUCTURE_NAMES]
    if bad or not names:
        raise InputError(f"unknown structure(s) {', '.join(bad) or '(none given)'}; choose from "
                         f"{', '.join(STRUCTURE_NAMES)}", "structures")
    return [n for n in STRUCTURE_NAMES if n in names]


def plan_structures(cohort_dir: StrPath, structures: Iterable[str], budget: int = 10,
                    subjects: int | None = None, curve: bool = True) -> list[dict[str, Any]]:
    """One run per subject (the first ``subjects`` of each group) and structure other than the tongue:
    tag "structure:NAME" (:func:`run_structure`), and for the airway also "baseline:airway". Subjects of
    a cohort written before the structures were labelled are refused."""
    from workbench.imaging.phantom import load_cohort
    from workbench.segmentation.structures import STRUCTURE_ENGINE, TEMPLATE_STRUCTURES

    names = [n for n in structures if n in TEMPLATE_STRUCTURES]
    if not names:
        return []
    entries = load_cohort(cohort_dir)
    count: dict[str, int] = {}
    tasks: list[dict[str, Any]] = []
    for e in entries:
        count[e.group] = count.get(e.group, 0) + 1
        if subjects and count[e.group] > subjects:
            continue
        for name in names:
            path = e.structure_labels(name)
            if path is None:
                raise InputError(f"subject {e.id} has no {name} label (a cohort written before the structures "
                                 "were labelled: regenerate it with `workbench phantom cohort`)", str(cohort_dir))
            target = {"id": e.id, "image": str(e.image), "labels": str(path)}
            base = {"group": e.group, "source": {"id": f"generic {name}"}, "target": target, "structure": name}
            tasks.append({**base, "tag": f"structure:{name}", "budget": budget, "curve": curve,
                          "engine": dict(STRUCTURE_ENGINE[name])})
            if name == "airway":
                tasks.append({**base, "tag": "baseline:airway", "budget": 0})
    return tasks


def run_structure(params: dict[str, Any]) -> dict[str, Any]:
    """One structure run (tags of :func:`plan_structures`): the engine from the generic template, automatic
    then with the oracle's gestures (its truth: the label's marching-cubes surface), or the airway's
    threshold baseline. Returns a row with the keys of :func:`run_one`'s (before = automatic, after =
    after the gestures; MHD against the truth label's surface)."""
    from workbench.imaging.io import read_volume
    from workbench.segmentation import structures as S
    from workbench.segmentation.metrics import rasterize
    from workbench.segmentation.oracle import Oracle, run_oracle

    t_start = time.perf_counter()
    name = params["structure"]
    tgt = params["target"]
    image = read_volume(tgt["image"])
    truth = read_volume(tgt["labels"])
    tv, tf = S.label_surface(truth)
    row: dict[str, Any] = {"tag": params["tag"], "group": params.get("group", ""),
                           "source": params["source"].get("id", ""), "target": tgt.get("id", ""),
                           "structure": name}
    if params["tag"].startswith("baseline:"):
        t0 = time.perf_counter()
        lab = S.airway_baseline(image)
        r = S.score(lab, truth, truth_surface=(tv, tf))
        t_auto = time.perf_counter() - t0
        row.update({"initial_dice": float("nan"), "initial_mhd": float("nan"), "before_dice": r["dice"],
                    "before_mhd": r["mhd"], "after_dice": r["dice"], "after_mhd": r["mhd"], "clicks": 0,
                    "auto_seconds": t_auto, "total_seconds": time.perf_counter() - t_start,
                    "curve_dice": [r["dice"]], "curve_mhd": [r["mhd"]]})
        return row
    model = S.structure_model(image, name, S.structure_params(name, **params.get("engine", {})))

    def measure() -> dict[str, float]:
        return S.score(rasterize(model.vertices, model.faces, image), truth, model.vertices, model.faces, (tv, tf))

    initial = measure()
    it = S.STRUCTURE_ITERATIONS
    t0 = time.perf_counter()
    model.auto_register(init_iterations=it["init_iterations"], deform_iterations=it["deform_iterations"],
                        prealign=S.STRUCTURE_PREALIGN[name])
    t_auto = time.perf_counter() - t0
    before = measure()
    curve = [before]
    clicks: list[Any] = []
    budget = int(params.get("budget", 10))
    if budget > 0:
        oracle = Oracle(tv, tf, image, budget=budget)
        clicks = run_oracle(model, oracle, int(params.get("iterations_per_click",
                                                          PROTOCOL_ITERATIONS["iterations_per_click"])),
                            after_click=lambda m, c: curve.append(measure()) if params.get("curve", True) else None)
        if not params.get("curve", True) and clicks:
            curve.append(measure())
    after = curve[-1]
    row.update({"initial_dice": initial["dice"], "initial_mhd": initial["mhd"], "before_dice": before["dice"],
                "before_mhd": before["mhd"], "after_dice": after["dice"], "after_mhd": after["mhd"],
                "clicks": len(clicks), "iterations": model.iteration, "auto_seconds": t_auto,
                "total_seconds": time.perf_counter() - t_start,
                "curve_dice": [c["dice"] for c in curve], "curve_mhd": [c["mhd"] for c in curve]})
    return row


def structures_summary(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per structure and method over all groups: the tongue's main runs ("engine", pairs), each
    other structure's engine runs and the airway's threshold baseline; mean and SD of Dice (%) and MHD
    (mm) before and after the gestures, and the runs' count."""
    rows = []
    tags = [("tongue", "engine", "main")] + [(n, "engine", f"structure:{n}") for n in ("mandible", "hyoid", "airway")]
    tags.append(("airway", "threshold baseline", "baseline:airway"))
    for name, method, tag in tags:
        rs = [r for r in results if r.get("tag") == tag and "error" not in r]
        if not rs:
            continue
        row: dict[str, Any] = {"structure": name, "method": method, "runs": len(rs),
                               "targets": len({r["target"] for r in rs})}
        for key in ("before_dice", "before_mhd", "after_dice", "after_mhd"):
            vals = np.array([r[key] for r in rs], dtype=float)
            row[f"{key}_mean"] = float(vals.mean())
            row[f"{key}_sd"] = float(vals.std(ddof=1)) if len(vals) > 1 else 0.0
        row["clicks_mean"] = float(np.mean([r["clicks"] for r in rs]))
        rows.append(row)
    return rows
