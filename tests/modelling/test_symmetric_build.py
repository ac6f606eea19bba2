"""The one build path (browser, server and ``workbench mesh subject`` alike) on an exactly left-right
symmetric surface: every _L/_R pair of the editable model's membership (what the Model tab shows and edits)
within 10 % in element count, mirrored fibre paths within 1 mm, and a mirrored edit keeps it so."""

from __future__ import annotations

import numpy as np
import pytest

from workbench.meshing.subject import boundary_surface, load_generic
from workbench.meshing.symmetry import bundle_pairs, symmetric_surface
from workbench.modelling import build_model

PLANE = 1.5  #: mm, the surface's mirror plane x = PLANE


@pytest.fixture(scope="module")
def symmetric_model():
    v, f = boundary_surface(load_generic("builtin").mesh)
    x, y, z = v.T  # a warp even in x: y and z bend with z and y only
    w = np.stack([1.06 * x, 0.93 * y + 2.5 * np.sin(z / 14.0), 1.04 * z + 2.0 * np.cos(y / 18.0)], axis=1)
    sv, sf = symmetric_surface(w + [PLANE, 4.0, -3.0], f, PLANE, tol=1e-6)
    return build_model(sv, sf, 5.0, subject_options={"lattice_divisions": (2.0, 4.0, 8.0), "iterations": 2})


def _pairs(model):
    fibres = {b.name: list(b.fibres) for b in model.muscles.bundles}
    return bundle_pairs(model.membership_counts(), fibres, PLANE)


def test_every_pair_is_symmetric_on_a_symmetric_surface(symmetric_model):
    model = symmetric_model
    assert model.mid_x == pytest.approx(PLANE, abs=1e-9)  # the model's mirror plane is the surface's
    pairs = _pairs(model)
    assert len(pairs) == 10
    for p in pairs:
        assert p.left > 0 and p.right > 0, p
        assert p.count_difference <= 0.10, p
        assert p.fibre_mirror_max <= 1.0, p


def test_a_mirrored_edit_keeps_the_pair_symmetric(symmetric_model):
    model = symmetric_model
    ed = model.editor
    f = ed.muscles.bundle("GGM_L").fibres[0]
    ed.apply("move_point", bundle="GGM_L", index=0, point=1, position=(f[1] + [-1.0, 2.0, 3.0]).tolist())
    other, j = ed.partner_fibre("GGM_L", 0, model.mid_x)
    assert (other, j) == ("GGM_R", 0)  # the pairing by mirror images finds the partner of the same index
    ed.apply("mirror_fibre", bundle="GGM_L", index=0, plane_x=model.mid_x, target=j)
    p = next(x for x in _pairs(model) if x.name == "GGM")
    assert p.count_difference <= 0.10 and p.fibre_mirror_max <= 1e-9
    ed.undo()
    ed.undo()


def test_a_saved_subject_folder_loads_as_the_same_editable_model(symmetric_model, tmp_path):
    """``workbench mesh subject`` writes this folder; the command line and the server load it back."""
    from workbench.modelling import load_editable

    folder = symmetric_model.subject.save(tmp_path / "subject")
    again = load_editable(str(folder))
    assert again.mesh.n_elements == symmetric_model.mesh.n_elements
    assert again.membership_counts() == symmetric_model.membership_counts()
    assert np.allclose(np.vstack(again.muscles.bundle("GGP_L").fibres),
                       np.vstack(symmetric_model.muscles.bundle("GGP_L").fibres), atol=1e-9)
