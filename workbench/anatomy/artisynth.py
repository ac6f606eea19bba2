"""Import of the ArtiSynth generic tongue (Buchaillard et al. 2009) and jaw-hyoid (Hannam et al. 2008) models.

Expected layout (upstream paths of ``artisynth_models``, under a folder ``PATH``)::

    PATH/models/tongue3d/geometry/{tongue.node, tongue.elem, CreateMuscles.mac, Fibers.mac,
                                   MuscleMaxForce.txt, jawAttachments.txt, hyoidAttachments.txt,
                                   tongueContourNodes.txt}
    PATH/models/tongue3d/exciters/*.art
    PATH/models/jawTongue/geometry/{ubcjaw_symmetric_teethsmoothed.obj, ubcmaxilla_symmetric_teethsmoothed.obj,
                                    ubchyoid_symmetric.obj, ubcmarkers.txt, ubcmarkers_named.DERIVED.csv}
    PATH/models/dynjaw/geometry/muscleInfo.txt         (optional: checks origin/insertion bodies)

``PATH`` may also be the ``models`` folder itself.

Frame and units
---------------
ArtiSynth's tongue frame: +x posterior, y lateral, +z up, metres. The workbench frame is RAS+ in metres:
``(x, y, z)_RAS = (y_A, -x_A, z_A)``, a proper rotation (Jacobians keep their sign). **No translation** is
added: the origin stays ArtiSynth's (the tongue tip lies near y = -0.057 m, the base near y = -0.131 m).

Left and right
--------------
One rule: bundles and muscles named ``_L`` / ``l...`` in ArtiSynth lie at y_A < 0, and map to x < 0 in
RAS+, the subject's left (``workbench/CONVENTIONS.md``). (Some upstream comments and the ``larynx_QL2``
export call the y_A < 0 side "right"; the importer ignores those labels.) Paired jaw-muscle points are made
exactly symmetric: the left point is the mirror of the right one, as ArtiSynth's coupled model does.

Numbering
---------
ANSYS ids are 1-based; the model is 0-based. The two styloid-process nodes of the full model (ids 4037 and
4042 in ``Fibers.mac``) are appended as nodes 947 (left, 4037) and 946 (right, 4042) at ArtiSynth's
positions (0.14984029, -/+0.035891287, 0.125) m in its frame; they belong to no element and are attached
to the fixed skull (``attachments["maxilla"]``). Hexahedra keep the ANSYS ``I J K L M N O P`` order, which
is VTK's hexahedron order (checked: every corner Jacobian must be positive).

Forces: ``MuscleMaxForce.txt`` gives the force of a muscle pair; each side's bundle gets half, SL all.
"""

from __future__ import annotations

import csv
import logging
from pathlib import Path
from typing import Any

import numpy as np

from workbench.anatomy import ansys
from workbench.anatomy.geometry import element_centroids, hex_jacobians
from workbench.anatomy.model import DEFAULT_MATERIAL, RigidBodySpec, TMJSpec, TongueJawModel
from workbench.errors import FormatError
from workbench.fem.mesh import Mesh
from workbench.muscles.bundles import AxialMuscle, Bundle, Exciter, ExciterTarget
from workbench.muscles.catalogue import COUPLED_DISABLED, PASSIVE_FRACTION, TABLE_2_2
from workbench.muscles.segments import build_exciters, functional_segments, segment_fibres
from workbench.types import FloatArray, StrPath

log = logging.getLogger(__name__)

#: ArtiSynth frame -> RAS+: x_RAS = y_A, y_RAS = -x_A, z_RAS = z_A.
ROTATION = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])

#: Styloid-process node ids of the full model and their 0-based index in the imported mesh, with their
#: ArtiSynth positions (m, ArtiSynth frame).
STYLOID_NODES: dict[int, tuple[int, tuple[float, float, float]]] = {
    4042: (946, (0.14984029, 0.035891287, 0.125)),
    4037: (947, (0.14984029, -0.035891287, 0.125)),
}

#: ArtiSynth marker body names -> workbench body names.
BODY_NAMES = {"jaw": "mandible", "cranium": "maxilla", "maxilla": "maxilla", "hyoid": "hyoid"}

JAW_MESHES = {
    "mandible": "ubcjaw_symmetric_teethsmoothed.obj",
    "maxilla": "ubcmaxilla_symmetric_teethsmoothed.obj",
    "hyoid": "ubchyoid_symmetric.obj",
}


def to_ras(points_a: np.ndarray) -> FloatArray:
    """(n, 3) ArtiSynth-frame points (m) -> RAS+ (m)."""
    return np.asarray(points_a, dtype=np.float64) @ ROTATION.T


def from_ras(points: np.ndarray) -> FloatArray:
    """Inverse of :func:`to_ras`."""
    return np.asarray(points, dtype=np.float64) @ ROTATION


def _resolve(path: StrPath) -> Path:
    p = Path(path)
    for cand in (p / "models", p):
        if (cand / "tongue3d" / "geometry" / "tongue.node").is_file():
            return cand
    raise FormatError("no ArtiSynth models here (expected models/tongue3d/geometry/tongue.node)", p)


def _need(path: Path) -> Path:
    if not path.is_file():
        raise FormatError("required file is missing", path)
    return path


def read_tongue(models: Path) -> dict[str, Any]:
    """Read the tongue files (ArtiSynth frame, 0-based, styloid nodes appended). Returns a dict with
    ``nodes_a`` (948, 3), ``hexes`` (740, 8), ``bundles`` (name -> (elements, fibres)), ``forces``,
    ``jaw``/``hyoid`` attachments, ``contour`` and ``exciters`` (ArtExciter list)."""
    g = models / "tongue3d" / "geometry"
    ids, xyz = ansys.read_nodes(_need(g / "tongue.node"))
    if not np.array_equal(ids, np.arange(1, len(ids) + 1)):
        raise FormatError("node ids must be 1..n in order", g / "tongue.node")
    n = len(ids)
    extra = np.zeros((len(STYLOID_NODES), 3))
    for idx, pos in STYLOID_NODES.values():
        extra[idx - n] = pos
    if n != 946:
        log.warning("tongue.node has %d nodes (946 expected); styloid nodes appended after them", n)
    nodes_a = np.vstack([xyz, extra])
    eids, conn = ansys.read_hex_elements(_need(g / "tongue.elem"))
    if not np.array_equal(eids, np.arange(1, len(eids) + 1)):
        raise FormatError("element ids must be 1..m in order", g / "tongue.elem")
    if conn.min() < 1 or conn.max() > n:
        raise FormatError(f"elements refer to nodes outside 1..{n}", g / "tongue.elem")
    hexes = conn - 1
    mac = _need(g / "CreateMuscles.mac")
    names = ansys.read_muscle_names(mac)
    elements = ansys.read_muscle_elements(mac)
    fibres = ansys.read_fibres(_need(g / "Fibers.mac"))
    if len(fibres) != len(names):
        raise FormatError(f"{len(fibres)} fibre muscles but {len(names)} names in CreateMuscles.mac", g / "Fibers.mac")
    styl = {k: v[0] for k, v in STYLOID_NODES.items()}
    bundles = {}
    for name, fib in zip(names, fibres):
        if name not in elements:
            raise FormatError(f"bundle {name} has no CM,{name},ELEM", mac)
        el = elements[name]
        if el.min() < 1 or el.max() > len(hexes):
            raise FormatError(f"bundle {name} refers to elements outside 1..{len(hexes)}", mac)
        out_f = []
        for f in fib:
            mapped = np.array([styl[int(i)] if int(i) in styl else int(i) - 1 for i in f], dtype=np.int64)
            bad = (mapped < 0) | ((mapped >= n) & ~np.isin(mapped, list(styl.values())))
            if np.any(bad):
                raise FormatError(f"fibre of {name} refers to unknown node ids {f[bad].tolist()}", g / "Fibers.mac")
            out_f.append(mapped)
        bundles[name] = (el - 1, out_f)
    forces = {}
    for lineno, line in enumerate(_need(g / "MuscleMaxForce.txt").read_text().splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        try:
            forces[parts[0]] = float(parts[1])
        except (IndexError, ValueError):
            raise FormatError(f"line {lineno}: expected 'NAME newtons'", g / "MuscleMaxForce.txt") from None
    exc_dir = models / "tongue3d" / "exciters"
    exciters = []
    for art in sorted(exc_dir.glob("*.art")) if exc_dir.is_dir() else []:
        exciters.extend(ansys.read_exciters(art))
    contour_path = g / "tongueContourNodes.txt"
    return {
        "nodes_a": nodes_a,
        "hexes": hexes,
        "names": names,
        "bundles": bundles,
        "forces": forces,
        "jaw": ansys.read_index_list(_need(g / "jawAttachments.txt")),
        "hyoid": ansys.read_index_list(_need(g / "hyoidAttachments.txt")),
        "contour": ansys.read_index_list(contour_path) if contour_path.is_file() else np.zeros(0, dtype=np.int64),
        "exciters": exciters,
    }


def read_markers(models: Path) -> dict[str, tuple[str, FloatArray]]:
    """Named jaw-model markers (ArtiSynth frame, m): name -> (workbench body, (3,) point).

    Coordinates from ``ubcmarkers.txt``; names and bodies from ``ubcmarkers_named.DERIVED.csv``.
    """
    g = models / "jawTongue" / "geometry"
    raw = np.loadtxt(_need(g / "ubcmarkers.txt")).reshape(-1, 3)
    path = _need(g / "ubcmarkers_named.DERIVED.csv")
    out: dict[str, tuple[str, FloatArray]] = {}
    with path.open() as fh:
        rows = [r for r in csv.DictReader(line for line in fh if not line.startswith("#"))]
    for r in rows:
        try:
            i = int(r["index"])
            p = np.array([float(r["x_m"]), float(r["y_m"]), float(r["z_m"])])
        except (KeyError, ValueError):
            raise FormatError("expected columns index,name,body,x_m,y_m,z_m", path) from None
        if i >= len(raw) or not np.allclose(raw[i], p, atol=1e-12):
            raise FormatError(f"marker {i} ({r['name']}) differs from ubcmarkers.txt", path)
        out[r["name"]] = (BODY_NAMES.get(r["body"], r["body"]), p)
    return out


def _mirror_a(p: np.ndarray) -> FloatArray:
    q = np.array(p, dtype=np.float64)
    q[..., 1] *= -1.0
    return q


def read_jaw(models: Path, markers: dict[str, tuple[str, FloatArray]]) -> dict[str, Any]:
    """Rigid bodies, jaw-hyoid muscles, TMJ and landmarks from the jaw-tongue geometry (RAS+)."""
    import trimesh

    g = models / "jawTongue" / "geometry"
    bodies = []
    for name, fname in JAW_MESHES.items():
        try:
            tm = trimesh.load(_need(g / fname), process=False, force="mesh")
        except ValueError as exc:
            raise FormatError(f"cannot read mesh: {exc}", g / fname) from None
        v = to_ras(np.asarray(tm.vertices))  # type: ignore[attr-defined]
        faces = np.asarray(tm.faces)  # type: ignore[attr-defined]
        bodies.append(RigidBodySpec.from_surface(name, v, faces, 2000.0, fixed=(name == "maxilla")))
    info = _muscle_info(models)
    muscles = []
    for group, entry in TABLE_2_2.items():
        key = group.lower()
        names = (f"r{key}_origin", f"r{key}_insertion")
        if not all(n in markers for n in names):
            log.warning("no markers for jaw muscle %s; skipped", group)
            continue
        ob, o_r = markers[names[0]]
        ib, i_r = markers[names[1]]
        if info and key in info and (BODY_NAMES.get(info[key][0]), BODY_NAMES.get(info[key][1])) != (ob, ib):
            raise FormatError(f"muscle {group}: marker bodies {ob}/{ib} disagree with muscleInfo.txt {info[key]}",
                              models / "dynjaw" / "geometry" / "muscleInfo.txt")
        for side, o, i in (("L", _mirror_a(o_r), _mirror_a(i_r)), ("R", o_r, i_r)):
            o_ras, i_ras = to_ras(o[None])[0], to_ras(i[None])[0]
            rest = float(np.linalg.norm(i_ras - o_ras))
            muscles.append(
                AxialMuscle(
                    f"{group}_{side}", ob, ib, o_ras, i_ras, entry.max_force, rest,
                    rest * entry.max_length_mm / entry.opt_length_mm, entry.tendon_ratio, PASSIVE_FRACTION,
                )
            )
    landmarks: dict[str, tuple[str, FloatArray]] = {}
    for name in ("lowerincisor", "upperincisor", "hyoidRef", "jawCom", "hyoidCom", "lbite", "rbite", "ltmj", "rtmj"):
        if name in markers:
            b, p = markers[name]
            landmarks[{"lowerincisor": "lower_incisor", "upperincisor": "upper_incisor"}.get(name, name)] = (
                b, to_ras(p[None])[0])
    tmj = None
    if "rtmj" in markers:
        r = markers["rtmj"][1]
        tmj = TMJSpec("mandible", to_ras(np.stack([_mirror_a(r), r])))
    return {"bodies": tuple(bodies), "muscles": tuple(muscles), "landmarks": landmarks, "tmj": tmj}


def _muscle_info(models: Path) -> dict[str, tuple[str, str]]:
    p = models / "dynjaw" / "geometry" / "muscleInfo.txt"
    if not p.is_file():
        return {}
    out = {}
    for line in p.read_text().splitlines():
        parts = line.split()
        if len(parts) >= 3:
            out[parts[0]] = (parts[1], parts[2])
    return out


def _art_exciters(raw: list[ansys.ArtExciter], bundles: list[Bundle]) -> list[Exciter]:
    """ArtiSynth sub-group exciters (``b/<k>/e/<i>``: element position, ``b/<k>/f/<i>``: fibre segment).

    Element-only targets drive the fibre segments lying in those elements when built with point-to-point
    fibres (see :mod:`workbench.anatomy.build`)."""
    out = []
    for ex in raw:
        if all(t.kind is None for t in ex.targets):
            continue  # whole-bundle lists duplicate the bundle/bilateral exciters built below
        per: dict[int, dict[str, list[int]]] = {}
        for t in ex.targets:
            if t.bundle >= len(bundles):
                raise FormatError(f"exciter {ex.name} targets bundle {t.bundle} of {len(bundles)}", "exciters")
            d = per.setdefault(t.bundle, {"e": [], "f": []})
            if t.kind is not None and t.index is not None:
                d[t.kind].append(t.index)
        targets = []
        for k, d in per.items():
            b = bundles[k]
            e = np.unique(d["e"]) if d["e"] else None
            f = np.unique(d["f"]) if d["f"] else None
            if e is not None and e.max() >= len(b.elements):
                raise FormatError(f"exciter {ex.name}: element {e.max()} of bundle {b.name} ({len(b.elements)})", "exciters")
            if f is not None and f.max() >= len(b.segments()):
                raise FormatError(f"exciter {ex.name}: fibre {f.max()} of bundle {b.name}", "exciters")
            targets.append(ExciterTarget(b.name, e, f))
        out.append(Exciter(f"artisynth:{ex.name}", tuple(targets), "group", "ArtiSynth exciter file"))
    return out


def import_artisynth(path: StrPath) -> TongueJawModel:
    """Read the ArtiSynth generic tongue + jaw-hyoid model under ``path`` into a :class:`TongueJawModel`.

    Raises :class:`~workbench.errors.FormatError` naming the file when something is missing or corrupt, or
    when an element has a non-positive corner Jacobian.
    """
    models = _resolve(path)
    t = read_tongue(models)
    nodes = to_ras(t["nodes_a"])
    hexes = t["hexes"]
    jac = hex_jacobians(nodes, hexes)
    if not np.all(jac > 0):
        if np.all(jac < 0):
            hexes = hexes[:, [3, 2, 1, 0, 7, 6, 5, 4]]
        else:
            bad = np.flatnonzero(np.any(jac <= 0, axis=1))
            raise FormatError(f"{len(bad)} element(s) have non-positive Jacobians (first: {bad[:5].tolist()})",
                              models / "tongue3d" / "geometry" / "tongue.elem")
    mesh = Mesh(nodes, {"hex8": hexes})
    forces = t["forces"]
    bundles = []
    for name in t["names"]:
        el, fib = t["bundles"][name]
        group = name.split("_")[0]
        total = forces.get(group)
        if total is None:
            raise FormatError(f"no max force for {group}", models / "tongue3d" / "geometry" / "MuscleMaxForce.txt")
        bundles.append(Bundle(name, el, tuple(fib), total if name == group else total / 2.0))
    markers = read_markers(models)
    jaw = read_jaw(models, markers)
    attachments = {"mandible": t["jaw"], "hyoid": t["hyoid"],
                   "maxilla": np.array(sorted(v[0] for v in STYLOID_NODES.values()), dtype=np.int64)}
    cent = element_centroids(mesh)
    segs = functional_segments(bundles, nodes, cent, t["jaw"])
    el_nodes = list(hexes)
    seg_fibres: dict[str, dict[str, np.ndarray]] = {}
    by_name = {b.name: b for b in bundles}
    for bname in by_name:
        parts = {s: p[bname] for s, p in segs.items() if bname in p}
        for s, pos in parts.items():
            seg_fibres.setdefault(s, {})[bname] = segment_fibres(by_name[bname], el_nodes, pos, parts, nodes, cent)
    active = [m for m in jaw["muscles"] if m.group not in COUPLED_DISABLED]
    exciters = build_exciters(bundles, active, segs, seg_fibres) + _art_exciters(t["exciters"], bundles)
    landmarks = dict(jaw["landmarks"])
    contour = t["contour"]
    if len(contour):
        tip = nodes[contour].argmax(axis=0)[1]
        landmarks["tongue_tip"] = ("tongue", nodes[contour[tip]])
    return TongueJawModel(
        name="artisynth-generic",
        mesh=mesh,
        bundles=tuple(bundles),
        attachments=attachments,
        bodies=jaw["bodies"],
        jaw_muscles=jaw["muscles"],
        disabled_muscles=tuple(f"{g}_{s}" for g in COUPLED_DISABLED for s in ("L", "R")),
        tmj=jaw["tmj"],
        exciters=tuple(exciters),
        landmarks=landmarks,
        contour_nodes=contour,
        material=dict(DEFAULT_MATERIAL),
        metadata={
            "source": "ArtiSynth generic tongue (Buchaillard et al. 2009) and jaw-hyoid (Hannam et al. 2008)",
            "source_path": str(models),
            "frame": "RAS+ = (y_A, -x_A, z_A), no translation, metres",
            "left_right": "_L = ArtiSynth y < 0 = RAS x < 0 (subject's left)",
            "styloid_nodes": "946 (right, id 4042), 947 (left, id 4037), attached to the fixed skull",
            "max_force": "MuscleMaxForce.txt, halved per side",
            "cite": "Buchaillard et al. 2009 JASA; Stavness et al. 2011",
        },
    )
