"""Fibre sets as files: JSON round trip, ArtiSynth's Fibers.mac against the ArtiSynth importer's node
polylines, and the refusal of a set that does not fit the mesh (naming the fibre)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from workbench.errors import FormatError, InputError
from workbench.modelling.fibre_files import check_fits, load_fibre_set, save_fibre_set
from workbench.muscles.editing import FibreEditor
from workbench.muscles.fibres import MuscleSet, with_fibres


def test_json_round_trip_and_bad_files(generic, tmp_path):
    path = save_fibre_set(generic.muscles, tmp_path / "set.json")
    back = load_fibre_set(path)
    assert back.to_json() == generic.muscles.to_json()
    with pytest.raises(InputError, match="no such"):
        load_fibre_set(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(FormatError):
        load_fibre_set(tmp_path / "bad.json")
    (tmp_path / "other.json").write_text(json.dumps({"format": "something else"}))
    with pytest.raises(FormatError):
        load_fibre_set(tmp_path / "other.json")
    with pytest.raises(InputError, match=".json"):
        save_fibre_set(generic.muscles, tmp_path / "set.txt")


def test_a_set_that_does_not_fit_is_refused_naming_the_fibre(generic):
    check_fits(generic.mesh, generic.muscles, generic.bundle_names)  # the model's own set fits
    b = generic.muscles.bundle("HG_R")
    far = [f.copy() for f in b.fibres]
    far[3] = far[3] + [0.0, 0.0, 80.0]  # 80 mm above the tongue
    bad = generic.muscles.with_bundle(with_fibres(b, far))
    with pytest.raises(InputError, match="fibre 3 of HG_R"):
        check_fits(generic.mesh, bad, generic.bundle_names)
    with pytest.raises(InputError, match="fibre 3 of HG_R"):
        generic.with_muscles(bad)
    renamed = MuscleSet(tuple(replace(x, name="XX_L") if x.name == "GH_L" else x for x in generic.muscles.bundles))
    with pytest.raises(InputError, match="XX_L"):
        check_fits(generic.mesh, renamed, generic.bundle_names)
    with pytest.raises(InputError, match="differ"):
        generic.with_muscles(renamed)


@pytest.mark.shared_data
def test_artisynth_fibers_mac_gives_the_importers_fibres(artisynth_dir, tmp_path):
    from workbench.anatomy.artisynth import import_artisynth
    from workbench.modelling import from_tongue_model

    model = import_artisynth(artisynth_dir)
    editable = from_tongue_model(model)
    mac = next(artisynth_dir.rglob("Fibers.mac"))
    got = load_fibre_set(mac, like=editable.muscles)
    # the importer's node polylines, in mm: an independent path through the node numbering and frame
    nodes_mm = model.mesh.nodes * 1e3
    assert got.names == [b.name for b in model.bundles]
    for b in model.bundles:
        mine = got.bundle(b.name)
        assert len(mine.fibres) == len(b.fibres)
        for f_node, f_pts in zip(b.fibres, mine.fibres):
            assert np.allclose(nodes_mm[f_node], f_pts, atol=1e-9)
        assert mine.radius == editable.muscles.bundle(b.name).radius
    check_fits(editable.mesh, got, editable.bundle_names)
    ed = FibreEditor(editable.mesh, got)
    assert sum(len(v) for v in ed.membership.elements.values()) > 0
    # the same file on the built-in generic tongue (another tongue, another place): refused, naming a fibre
    from workbench.meshing.subject import load_generic

    builtin = from_tongue_model(load_generic("builtin"))
    shifted = MuscleSet(tuple(with_fibres(b, [f + [0.0, 0.0, 120.0] for f in b.fibres]) for b in got.bundles))
    with pytest.raises(InputError, match=r"fibre \d+ of [A-Z]+"):
        check_fits(builtin.mesh, shifted, builtin.bundle_names)
