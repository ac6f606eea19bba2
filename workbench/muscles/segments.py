"""Functional segments and the exciters that group bundles, segments and jaw muscles.

Segments (thesis 3.1.3): each side's GG (GGP + GGM + GGA pooled), VERT and TRANS are cut into five parts
``a`` (posterior) .. ``e`` (anterior) with equal element counts; STY into ``p`` (posterior half, towards the
styloid process) and ``a`` (anterior half, within the tongue).

* VERT, TRANS, STY: ordered by the anterior coordinate (+y, RAS+) of the element centroids.
* GG fans out from the genial tubercle, so its parts are ordered by the fan angle of the element
  centroid around the fan's origin in the sagittal (y, z) plane, from the posterior-inferior fibres
  (towards the hyoid) to the anterior-superior ones (towards the tip).

A segment drives the fibre segments of its bundle that lie in its elements (both end nodes belong to a
segment element; fibre segments outside every element, such as STY's run to the styloid, go to the
segment whose element centroids are nearest to the segment's midpoint).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from workbench.errors import InputError
from workbench.muscles.bundles import AxialMuscle, Bundle, Exciter, ExciterTarget, split_name
from workbench.muscles.catalogue import JAW_CLOSERS, JAW_OPENERS, SEGMENTED
from workbench.types import FloatArray, IntArray


def _quantile_split(keys: FloatArray, n: int) -> IntArray:
    """Label 0..n-1 per item by ascending key with (nearly) equal counts."""
    order = np.argsort(keys, kind="stable")
    labels = np.empty(len(keys), dtype=np.int64)
    labels[order] = (np.arange(len(keys)) * n) // max(len(keys), 1)
    return labels


def fan_origin(bundles: Sequence[Bundle], nodes: FloatArray, attached: IntArray | None = None) -> FloatArray:
    """(3,) origin of a fan of fibres: mean of the fibre end nodes attached to a bone (``attached``), else
    of the most anterior-inferior fibre ends."""
    ends = np.concatenate([[f[0], f[-1]] for b in bundles for f in b.fibres]) if bundles else np.zeros(0, int)
    if len(ends) == 0:
        raise InputError("fan has no fibres", "segments")
    if attached is not None:
        hit = ends[np.isin(ends, attached)]
        if len(hit):
            return nodes[hit].mean(axis=0)
    p = nodes[ends]
    score = p[:, 1] - p[:, 2]  # anterior and inferior
    k = max(1, len(p) // 4)
    return p[np.argsort(score)[-k:]].mean(axis=0)


def functional_segments(
    bundles: Sequence[Bundle],
    nodes: FloatArray,
    centroids: FloatArray,
    attached: IntArray | None = None,
) -> dict[str, dict[str, IntArray]]:
    """Split the segmented muscles of a model.

    Parameters
    ----------
    bundles: the model's bundles. nodes: (n, 3) mesh nodes, m. centroids: (m, 3) element centroids, m.
    attached: node indices attached to the mandible (to locate the GG fan origin).

    Returns
    -------
    segment name with side (``"GGa_L"``) -> bundle name -> (k,) int positions into ``bundle.elements``.
    """
    by_name = {b.name: b for b in bundles}
    out: dict[str, dict[str, IntArray]] = {}
    for muscle, (labels, groups) in SEGMENTED.items():
        for side in ("L", "R"):
            members = [by_name[f"{g}_{side}"] for g in groups if f"{g}_{side}" in by_name]
            if not members:
                continue
            owner = np.concatenate([np.full(len(b.elements), i) for i, b in enumerate(members)])
            pos = np.concatenate([np.arange(len(b.elements)) for b in members])
            el = np.concatenate([b.elements for b in members])
            c = centroids[el]
            if muscle == "GG":
                d = c - fan_origin(members, nodes, attached)
                # fan angle: 0 = straight back, negative = down towards the hyoid, > 90 deg = up and forward
                keys = np.arctan2(d[:, 2], -d[:, 1])
            else:
                keys = c[:, 1]
            lab = _quantile_split(keys, len(labels))
            names = dict(enumerate(labels))
            for k, label in names.items():
                seg = f"{muscle}{label}_{side}"
                sel = lab == k
                out[seg] = {
                    members[i].name: np.sort(pos[sel & (owner == i)]) for i in range(len(members)) if np.any(sel & (owner == i))
                }
    return out


def segment_fibres(bundle: Bundle, element_nodes: Sequence[IntArray], positions: IntArray,
                   all_positions: dict[str, IntArray], nodes: FloatArray, centroids: FloatArray) -> IntArray:
    """Fibre-segment positions (into ``bundle.segments()``) that a functional segment drives.

    Parameters
    ----------
    bundle: the bundle. element_nodes: node indices per mesh element (global order).
    positions: positions into ``bundle.elements`` of this functional segment.
    all_positions: segment name -> positions, for all functional segments of this bundle (a partition).
    nodes, centroids: mesh nodes and element centroids (m).
    """
    segs = bundle.segments()
    if len(segs) == 0:
        return np.zeros(0, dtype=np.int64)
    names = sorted(all_positions)
    # for every fibre segment find the functional segment owning it
    owner = np.full(len(segs), -1)
    for si, name in enumerate(names):
        for p in all_positions[name]:
            en = element_nodes[bundle.elements[p]]
            inside = np.isin(segs[:, 0], en) & np.isin(segs[:, 1], en) & (owner < 0)
            owner[inside] = si
    if np.any(owner < 0):
        mids = nodes[segs[owner < 0]].mean(axis=1)
        best = np.full(len(mids), np.inf)
        lab = np.zeros(len(mids), dtype=np.int64)
        for si, name in enumerate(names):
            c = centroids[bundle.elements[all_positions[name]]]
            if len(c) == 0:
                continue
            d = np.min(np.linalg.norm(mids[:, None, :] - c[None, :, :], axis=2), axis=1)
            better = d < best
            best[better], lab[better] = d[better], si
        owner[owner < 0] = lab
    me = [n for n in names if np.array_equal(all_positions[n], positions)]
    if not me:
        raise InputError("positions are not one of the bundle's segments", bundle.name)
    return np.flatnonzero(owner == names.index(me[0]))


def build_exciters(
    bundles: Sequence[Bundle],
    jaw_muscles: Sequence[AxialMuscle],
    segments: dict[str, dict[str, IntArray]] | None = None,
    segment_segments: dict[str, dict[str, IntArray]] | None = None,
) -> list[Exciter]:
    """Exciters for every bundle and jaw muscle (per side and bilateral), every functional segment (per side
    and bilateral) and the jaw openers / closers groups.

    ``segment_segments`` gives, per segment and bundle, the fibre-segment positions (from
    :func:`segment_fibres`); without it the segment exciters drive elements only.
    """
    out: list[Exciter] = []
    groups: dict[str, list[str]] = {}
    for b in bundles:
        out.append(Exciter(b.name, (ExciterTarget(b.name),), "bundle", f"bundle {b.name}"))
        groups.setdefault(b.group, []).append(b.name)
    for g, names in groups.items():
        if len(names) > 1 or names[0] != g:
            out.append(Exciter(g, tuple(ExciterTarget(n) for n in names), "bilateral", f"{g} both sides"))
    jaw_groups: dict[str, list[str]] = {}
    for m in jaw_muscles:
        out.append(Exciter(m.name, (ExciterTarget(m.name),), "jaw", f"jaw muscle {m.name}"))
        jaw_groups.setdefault(m.group, []).append(m.name)
    for g, names in jaw_groups.items():
        if len(names) > 1 or names[0] != g:
            out.append(Exciter(g, tuple(ExciterTarget(n) for n in names), "jaw", f"jaw muscle {g} both sides"))
    if segments:
        bilateral: dict[str, list[ExciterTarget]] = {}
        for seg, parts in segments.items():
            targets = []
            for bname, pos in parts.items():
                fs = None if segment_segments is None else segment_segments.get(seg, {}).get(bname)
                targets.append(ExciterTarget(bname, pos, fs))
            out.append(Exciter(seg, tuple(targets), "segment", f"functional segment {seg}"))
            base, _side = split_name(seg)
            bilateral.setdefault(base, []).extend(targets)
        for base, targets in bilateral.items():
            out.append(Exciter(base, tuple(targets), "segment", f"functional segment {base} both sides"))
    names_present = {m.name for m in jaw_muscles}
    for label, members in (("jaw_openers", JAW_OPENERS), ("jaw_closers", JAW_CLOSERS)):
        t = tuple(ExciterTarget(f"{g}_{s}") for g in members for s in ("L", "R") if f"{g}_{s}" in names_present)
        if t:
            out.append(Exciter(label, t, "jaw", label.replace("_", " ")))
    return out
