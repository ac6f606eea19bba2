"""Muscle catalogue: names, maximum forces, cross-sections, jaw-muscle parameters, interdigitation, segments.

Sources (restated, numbers only):

* Thesis Table 2.1 (Buchaillard et al. 2009): tongue bundles, max force (N) and CSA (mm^2).
* ``MuscleMaxForce.txt`` of the ArtiSynth generic tongue: the forces ArtiSynth actually uses (smaller).
* Thesis Table 2.2 (Stavness 2010) and ArtiSynth's jaw model: Peck muscle parameters per jaw-hyoid
  muscle: max force (N), optimal and maximum length (mm, overwritten by the rest length when a model is
  built; the ratio max/opt is kept), tendon ratio.
* Interdigitation: pairs of muscle groups whose bundles share elements in the generic tongue of
  Buchaillard et al. (2009) (every pair with shared elements there is listed; the thesis' example
  TRANS-VERT is one of them), plus HG-TRANS and STY-TRANS (thesis appendix A.1.1).
* Functional segments (thesis 3.1.3, after Fang et al. 2009): GG, VERT and TRANS split into five
  segments a (posterior) .. e (anterior); STY into STYa (anterior, within the tongue) and STYp (posterior,
  towards the styloid process).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench.errors import InputError
from workbench.types import BoolArray

#: Tongue muscle groups, in the order of the ArtiSynth macro files.
TONGUE_GROUPS: tuple[str, ...] = ("GGP", "GGM", "GGA", "STY", "GH", "MH", "HG", "VERT", "TRANS", "IL", "SL")

#: Groups without sides (one midline bundle).
MIDLINE_GROUPS: frozenset[str] = frozenset({"SL"})

TONGUE_FULL_NAMES: dict[str, str] = {
    "GGP": "genioglossus posterior",
    "GGM": "genioglossus medial",
    "GGA": "genioglossus anterior",
    "STY": "styloglossus",
    "GH": "geniohyoid",
    "MH": "mylohyoid",
    "HG": "hyoglossus",
    "VERT": "verticalis",
    "TRANS": "transversus",
    "IL": "inferior longitudinal",
    "SL": "superior longitudinal",
}


@dataclass(frozen=True)
class TongueMuscleEntry:
    """One row of Table 2.1: max force (N) and cross-sectional area (mm^2) of a muscle pair."""

    group: str
    max_force: float
    csa_mm2: float


#: Thesis Table 2.1.
TABLE_2_1: dict[str, TongueMuscleEntry] = {
    g: TongueMuscleEntry(g, f, a)
    for g, f, a in [
        ("GGA", 32.8, 82.0),
        ("GGM", 22.0, 55.0),
        ("GGP", 67.2, 168.0),
        ("VERT", 36.4, 91.0),
        ("TRANS", 90.8, 227.0),
        ("IL", 16.4, 41.0),
        ("SL", 34.4, 86.0),
        ("STY", 43.6, 109.0),
        ("HG", 118.0, 295.0),
        ("MH", 35.4, 88.0),
        ("GH", 32.0, 80.0),
    ]
}

#: Max force (N, both sides together) used by ArtiSynth's generic tongue (``MuscleMaxForce.txt``); the
#: importer reads the file itself, this copy serves the built-in model.
ARTISYNTH_TONGUE_FORCES: dict[str, float] = {
    "GGA": 18.0,
    "GGM": 12.0,
    "GGP": 37.0,
    "STY": 24.0,
    "HG": 65.0,
    "VERT": 20.0,
    "TRANS": 50.0,
    "IL": 9.0,
    "SL": 19.0,
    "GH": 17.5,
    "MH": 39.0,
}


@dataclass(frozen=True)
class JawMuscleEntry:
    """A jaw-hyoid muscle (per side).

    max_force N; csa_mm2 from Table 2.2 (None where the table has none); opt_length_mm / max_length_mm /
    tendon_ratio: Peck parameters (lengths are replaced by the rest length x their ratio when built);
    origin / insertion: body names; role: ``"closer"``, ``"opener"`` or ``"hyoid"``.
    """

    group: str
    full_name: str
    max_force: float
    csa_mm2: float | None
    opt_length_mm: float
    max_length_mm: float
    tendon_ratio: float
    origin: str
    insertion: str
    role: str


_SP_FORCE = 66.9 / 0.7 * 0.3  # superior head reported as 30 % of the lateral pterygoid

#: Thesis Table 2.2 with the Peck parameters of ArtiSynth's jaw model. Origins on the cranium are given as
#: ``"maxilla"`` (cranium and maxilla are one fixed body here).
TABLE_2_2: dict[str, JawMuscleEntry] = {
    e.group: e
    for e in [
        JawMuscleEntry("AT", "anterior temporal", 158.0, 395.0, 75.54, 95.92, 0.5, "maxilla", "mandible", "closer"),
        JawMuscleEntry("MT", "middle temporal", 95.6, 239.0, 65.81, 93.36, 0.48, "maxilla", "mandible", "closer"),
        JawMuscleEntry("PT", "posterior temporal", 75.6, 189.0, 77.11, 101.08, 0.51, "maxilla", "mandible", "closer"),
        JawMuscleEntry("SM", "superficial masseter", 190.4, 476.0, 51.46, 66.88, 0.46, "maxilla", "mandible", "closer"),
        JawMuscleEntry("DM", "deep masseter", 81.6, 204.0, 29.07, 44.85, 0.29, "maxilla", "mandible", "closer"),
        JawMuscleEntry("MP", "medial pterygoid", 174.8, 437.0, 40.51, 50.63, 0.64, "maxilla", "mandible", "closer"),
        JawMuscleEntry("SP", "superior lateral pterygoid", _SP_FORCE, 72.0, 27.7, 37.7, 0.0, "maxilla", "mandible", "opener"),
        JawMuscleEntry("IP", "inferior lateral pterygoid", 66.9, 167.0, 31.5, 41.5, 0.0, "maxilla", "mandible", "opener"),
        JawMuscleEntry("AD", "anterior digastric", 40.0, 100.0, 35.1, 45.1, 0.0, "mandible", "hyoid", "opener"),
        JawMuscleEntry("PD", "posterior digastric", 40.0, None, 35.1, 45.1, 0.0, "maxilla", "hyoid", "hyoid"),
        JawMuscleEntry("AM", "anterior mylohyoid", 35.4, None, 35.1, 45.1, 0.0, "mandible", "hyoid", "opener"),
        JawMuscleEntry("PM", "posterior mylohyoid", 35.4, None, 35.1, 45.1, 0.0, "mandible", "hyoid", "opener"),
        JawMuscleEntry("GH", "geniohyoid", 32.0, 80.0, 35.1, 45.1, 0.0, "mandible", "hyoid", "opener"),
        JawMuscleEntry("SH", "stylohyoid", 0.39 * 40.0, None, 35.1, 45.1, 0.0, "maxilla", "hyoid", "hyoid"),
    ]
}

#: Jaw-muscle groups the coupled model switches off (the FE tongue carries GH and MH instead).
COUPLED_DISABLED: tuple[str, ...] = ("GH", "AM", "PM")
#: Jaw closers and openers (thesis 3.3.2: openers SP, IP, AM, PM, AD up to 10 %, closers up to 5 %).
JAW_CLOSERS: tuple[str, ...] = ("AT", "MT", "PT", "SM", "DM", "MP")
JAW_OPENERS: tuple[str, ...] = ("SP", "IP", "AM", "PM", "AD")
#: Passive force fraction of the Peck muscles.
PASSIVE_FRACTION = 0.015

#: Pairs of groups that interdigitate (share elements).
INTERDIGITATING: frozenset[frozenset[str]] = frozenset(
    frozenset(p)
    for p in [
        ("GGP", "GGM"),
        ("GGM", "GGA"),
        ("GGP", "STY"),
        ("GGP", "TRANS"),
        ("GGM", "TRANS"),
        ("GGA", "TRANS"),
        ("STY", "HG"),
        ("STY", "IL"),
        ("STY", "SL"),
        ("VERT", "TRANS"),
        ("VERT", "IL"),
        ("VERT", "SL"),
        ("TRANS", "IL"),
        ("TRANS", "SL"),
        ("IL", "SL"),
        # thesis appendix A.1.1: HG and STY insert into the posterior tongue interdigitating with TRANS
        ("HG", "TRANS"),
        ("STY", "TRANS"),
    ]
)


def interdigitates(a: str, b: str) -> bool:
    """Whether two bundles may share elements: same group, or interdigitating groups on the same side
    (a midline bundle such as SL pairs with either side)."""
    from workbench.muscles.bundles import split_name

    ga, sa = split_name(a)
    gb, sb = split_name(b)
    if sa is not None and sb is not None and sa != sb:
        return False
    if ga == gb:
        return a == b
    return frozenset((ga, gb)) in INTERDIGITATING


def interdigitation_matrix(names: list[str] | tuple[str, ...]) -> BoolArray:
    """(n, n) bool matrix over bundle names (diagonal True)."""
    n = len(names)
    m = np.zeros((n, n), dtype=bool)
    for i in range(n):
        for j in range(n):
            m[i, j] = i == j or interdigitates(names[i], names[j])
    return m


def bundle_names() -> list[str]:
    """The 21 bundle names in ArtiSynth order (GGP_L, GGP_R, ..., IL_R, SL)."""
    out = []
    for g in TONGUE_GROUPS:
        if g in MIDLINE_GROUPS:
            out.append(g)
        else:
            out += [f"{g}_L", f"{g}_R"]
    return out


#: Functional segments: muscle -> (segment labels, groups pooled). "GG" pools GGP, GGM and GGA.
SEGMENTED: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "GG": (("a", "b", "c", "d", "e"), ("GGP", "GGM", "GGA")),
    "VERT": (("a", "b", "c", "d", "e"), ("VERT",)),
    "TRANS": (("a", "b", "c", "d", "e"), ("TRANS",)),
    "STY": (("p", "a"), ("STY",)),
}


def segment_names(side: str | None = None) -> list[str]:
    """Names of all functional segments, e.g. ``GGa_L`` .. ``STYa_R`` (bilateral names without side)."""
    out = []
    for m, (labels, _) in SEGMENTED.items():
        for lab in labels:
            out.append(f"{m}{lab}" + ("" if side is None else f"_{side}"))
    return out


def jaw_entry(group: str) -> JawMuscleEntry:
    try:
        return TABLE_2_2[group]
    except KeyError:
        raise InputError(f"unknown jaw muscle {group!r}; known: {', '.join(TABLE_2_2)}", "jaw muscle") from None
