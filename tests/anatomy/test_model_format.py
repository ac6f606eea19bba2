"""The workbench model format: exact round trip, versioning, clear errors on bad folders."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from workbench.anatomy.generic import default_model
from workbench.anatomy.model import TongueJawModel, mass_properties
from workbench.errors import FormatError, InputError
from workbench.fem.mesh import Mesh
from workbench.muscles.bundles import Bundle


def test_round_trip_is_exact(tmp_path: Path) -> None:
    m = default_model()
    m.save(tmp_path / "m")
    doc = json.loads((tmp_path / "m" / "model.json").read_text())
    assert doc["format"] == "workbench.tongue_jaw_model" and doc["version"] == 1
    back = TongueJawModel.load(tmp_path / "m")
    assert np.array_equal(back.mesh.nodes, m.mesh.nodes)
    assert np.array_equal(back.mesh.cells["hex8"], m.mesh.cells["hex8"])
    for a, b in zip(m.bodies, back.bodies):
        assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
        assert a.mass == b.mass and np.array_equal(a.inertia, b.inertia)
    assert [b.to_json() for b in back.bundles] == [b.to_json() for b in m.bundles]
    assert [e.to_json() for e in back.exciters] == [e.to_json() for e in m.exciters]
    assert back.tmj.to_json() == m.tmj.to_json()
    assert {k: v.tolist() for k, v in back.attachments.items()} == {k: v.tolist() for k, v in m.attachments.items()}
    assert back.summary() == m.summary()
    # saving the loaded model gives the same JSON
    back.save(tmp_path / "n")
    assert (tmp_path / "n" / "model.json").read_text() == (tmp_path / "m" / "model.json").read_text()


def test_bad_folders(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="not a workbench model folder"):
        TongueJawModel.load(tmp_path)
    m = default_model()
    m.save(tmp_path / "m")
    j = tmp_path / "m" / "model.json"
    doc = json.loads(j.read_text())
    doc["version"] = 99
    j.write_text(json.dumps(doc))
    with pytest.raises(FormatError, match="version 99"):
        TongueJawModel.load(tmp_path / "m")
    doc["version"] = 1
    doc["format"] = "something.else"
    j.write_text(json.dumps(doc))
    with pytest.raises(FormatError, match="format"):
        TongueJawModel.load(tmp_path / "m")
    j.write_text("{ not json")
    with pytest.raises(FormatError, match="cannot parse"):
        TongueJawModel.load(tmp_path / "m")
    m.save(tmp_path / "k")
    (tmp_path / "k" / "arrays.npz").write_bytes(b"garbage")
    with pytest.raises(FormatError, match="arrays"):
        TongueJawModel.load(tmp_path / "k")


def test_invalid_models_are_refused() -> None:
    m = default_model()
    with pytest.raises(InputError, match="refers to element"):
        m.with_bundles([Bundle("X", [10_000], ([0, 1],), 1.0)])
    with pytest.raises(InputError, match="unique"):
        m.with_bundles([m.bundles[0], m.bundles[0]])
    with pytest.raises(InputError, match="no bundle"):
        m.bundle("nope")


def test_mass_properties_of_a_box() -> None:
    # unit-density box 2 x 3 x 4 centred at (1, 2, 3): mass 24, inertia m/12 (b^2 + c^2) ...
    import trimesh

    box = trimesh.creation.box(extents=(2.0, 3.0, 4.0))
    v = np.asarray(box.vertices) + [1.0, 2.0, 3.0]
    mass, com, inertia = mass_properties(v, np.asarray(box.faces), 1.0)
    assert mass == pytest.approx(24.0) and np.allclose(com, [1, 2, 3])
    assert np.allclose(np.diag(inertia), [24 / 12 * (9 + 16), 24 / 12 * (4 + 16), 24 / 12 * (4 + 9)])
    assert np.allclose(inertia - np.diag(np.diag(inertia)), 0.0, atol=1e-12)
    # inward faces give the same result
    m2, c2, i2 = mass_properties(v, np.asarray(box.faces)[:, ::-1], 1.0)
    assert m2 == pytest.approx(mass) and np.allclose(i2, inertia)


def test_mesh_accepts_only_known_cells() -> None:
    with pytest.raises(InputError):
        Mesh(np.zeros((3, 3)), {"hex8": np.array([[0, 1, 2, 0, 1, 2, 0, 5]])})
