"""Muscle catalogue (thesis Tables 2.1 / 2.2, interdigitation, segments) and the bundle data structures."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from workbench.errors import InputError
from workbench.muscles.bundles import AxialMuscle, Bundle, Exciter, ExciterTarget, split_name
from workbench.muscles.catalogue import (
    JAW_CLOSERS,
    JAW_OPENERS,
    TABLE_2_1,
    TABLE_2_2,
    bundle_names,
    interdigitates,
    interdigitation_matrix,
    segment_names,
)
from workbench.muscles.segments import _quantile_split

THESIS = Path(__file__).resolve().parents[2].parent / "shared" / "seed" / "000_a21b299a1e0d3511.txt"


def test_forces_follow_40_newton_per_square_cm() -> None:
    # Buchaillard / Peck: max force = CSA x 40 N/cm^2 (0.4 N/mm^2), an independent check of the tables
    for e in TABLE_2_1.values():
        assert e.max_force == pytest.approx(0.4 * e.csa_mm2, abs=0.25), e.group
    for e in TABLE_2_2.values():
        if e.csa_mm2 is not None:
            assert e.max_force == pytest.approx(0.4 * e.csa_mm2, abs=0.2), e.group


def _row(text: str, start: str, label: str, n: int) -> list[str]:
    """The first n numbers after ``label`` (as text: the extracted PDF text glues page numbers to the last)."""
    i = text.index(start)
    j = text.index(label, i) + len(label)
    return re.findall(r"\d+(?:\.\d+)?", text[j:j + 200])[:n]


def _same(value: float, token: str) -> bool:
    return token.startswith(f"{value:g}") or float(token) == pytest.approx(value, abs=0.05)


@pytest.mark.shared_data
def test_tables_match_thesis_text() -> None:
    if not THESIS.is_file():
        pytest.skip("thesis text absent")
    s = THESIS.read_text(encoding="utf-8", errors="replace")
    t = s.index("Table 2.1. Max force and CSA for muscle bundles in the generic tongue model(Buchaillard")
    intr = ["GGA", "GGM", "GGP", "VERT", "TRANS", "IL", "SL"]
    sub = s[s.index("Intrinsic Muscles", t):]
    forces = _row(sub, "Intrinsic Muscles", "Max Force (N)", 7)
    csa = _row(sub, "Intrinsic Muscles", "CSA(mm2)", 7)
    for g, f, a in zip(intr, forces, csa):
        assert _same(TABLE_2_1[g].max_force, f) and _same(TABLE_2_1[g].csa_mm2, a), g
    ext = ["STY", "HG", "MH", "GH"]
    f2 = _row(sub, "Extrinsic Muscles", "Max Force (N)", 4)
    a2 = _row(sub, "Extrinsic Muscles", "CSA (mm2)", 4)
    for g, f, a in zip(ext, f2, a2):
        assert _same(TABLE_2_1[g].max_force, f) and _same(TABLE_2_1[g].csa_mm2, a), g
    sub = s[s.index("Jaw Closers AT MT PT SM DM MP"):]
    cl = _row(sub, "Jaw Closers", "Max Force (N)", 6)
    ca = _row(sub, "Jaw Closers", "CSA(mm2)", 6)
    for g, f, a in zip(JAW_CLOSERS, cl, ca):
        assert _same(TABLE_2_2[g].max_force, f) and _same(TABLE_2_2[g].csa_mm2, a), g
    op = _row(sub, "Jaw Openers", "Max Force (N)", 3)
    oa = _row(sub, "Jaw Openers", "CSA (mm2)", 3)
    for g, f, a in zip(("SP", "IP", "AD"), op, oa):
        assert _same(TABLE_2_2[g].max_force, f) and _same(TABLE_2_2[g].csa_mm2, a), g


def test_interdigitation() -> None:
    names = bundle_names()
    assert len(names) == 21 and names[0] == "GGP_L" and names[-1] == "SL"
    m = interdigitation_matrix(names)
    assert m.shape == (21, 21) and np.array_equal(m, m.T) and m.diagonal().all()
    assert interdigitates("TRANS_L", "VERT_L")  # the thesis' example
    assert not interdigitates("TRANS_L", "VERT_R")  # sides do not mix
    assert interdigitates("SL", "TRANS_R") and interdigitates("SL", "TRANS_L")  # midline SL with both
    assert not interdigitates("GGP_L", "GGP_R")
    assert not interdigitates("GH_L", "SL")


def test_segment_names_and_roles() -> None:
    assert segment_names("L")[:5] == ["GGa_L", "GGb_L", "GGc_L", "GGd_L", "GGe_L"]
    assert "STYp" in segment_names() and "STYa" in segment_names()
    assert set(JAW_OPENERS) == {"SP", "IP", "AM", "PM", "AD"}
    assert all(TABLE_2_2[g].role == "closer" for g in JAW_CLOSERS)


def test_quantile_split_balanced() -> None:
    lab = _quantile_split(np.array([5.0, 1.0, 4.0, 2.0, 3.0, 0.0, 9.0, 8.0, 7.0, 6.0]), 5)
    assert np.bincount(lab).tolist() == [2, 2, 2, 2, 2]
    assert lab[5] == 0 and lab[6] == 4  # smallest key in segment a, largest in e


def test_bundle_structure() -> None:
    b = Bundle("GGP_L", [3, 1], ([0, 1, 2], [5, 4]), 18.5)
    assert (b.group, b.side) == ("GGP", "L")
    assert b.segments().tolist() == [[0, 1], [1, 2], [5, 4]]
    assert b.fibre_nodes().tolist() == [0, 1, 2, 4, 5]
    b2 = Bundle.from_json(b.to_json())
    assert b2.to_json() == b.to_json()
    assert b.with_fibres([[7, 8]]).segments().tolist() == [[7, 8]]
    assert b.with_elements([9]).elements.tolist() == [9]
    assert split_name("SL") == ("SL", None) and split_name("STYp_R") == ("STYp", "R")
    with pytest.raises(InputError, match="at least 2"):
        Bundle("X", [0], ([3],), 1.0)
    with pytest.raises(InputError, match="max_force"):
        Bundle("X", [0], ([3, 4],), -1.0)
    with pytest.raises(InputError):
        Bundle("X", [-1], ([3, 4],), 1.0)


def test_axial_muscle_and_exciter_json() -> None:
    m = AxialMuscle("AT_L", "maxilla", "mandible", [0, 0, 0.1], [0, 0, 0], 158.0, 0.1, 0.127, 0.5)
    assert m.rest_length == pytest.approx(0.1) and (m.group, m.side) == ("AT", "L")
    assert AxialMuscle.from_json(m.to_json()).to_json() == m.to_json()
    with pytest.raises(InputError):
        AxialMuscle("AT_L", "maxilla", "mandible", [0, 0, 0.1], [0, 0, 0], 158.0, 0.1, 0.05)
    e = Exciter("GGa_L", (ExciterTarget("GGP_L", [0, 2], [1]), ExciterTarget("GGM_L")), "segment")
    back = Exciter.from_json(e.to_json())
    assert back.target_names() == ["GGP_L", "GGM_L"]
    assert back.targets[0].elements.tolist() == [0, 2] and back.targets[1].elements is None
