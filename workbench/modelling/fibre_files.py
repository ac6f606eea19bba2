"""Fibre sets as files, and the check that a fibre set fits a mesh.

* JSON (``.json``): the workbench's muscle set (:class:`~workbench.muscles.fibres.MuscleSet`, mm here).
* ArtiSynth / ANSYS macro (``.mac``): ArtiSynth's ``Fibers.mac`` (``FIBER(k, f, m) = node id``, the
  k-th node of fibre f of muscle m). Its node ids refer to the ANSYS node file of the same folder
  (``tongue.node``, metres in ArtiSynth's frame) and its muscles are named, in order, by the
  ``muscleName(m)`` lines of ``CreateMuscles.mac`` there; the two styloid-process ids of the full model
  are placed as the ArtiSynth importer places them (:mod:`workbench.anatomy.artisynth`). Points become
  RAS+ millimetres. The file has no capture radii or forces: they are taken from the set it replaces.

A fibre set fits a mesh when every one of its bundles is a bundle of the model and every fibre comes
within its bundle's capture radius of the mesh (of an element's node or centre); otherwise
:func:`check_fits` raises an InputError naming the first fibre that does not.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from workbench.errors import FormatError, InputError
from workbench.fem.mesh import Mesh
from workbench.muscles.editing import resample
from workbench.muscles.fibres import FibreBundle, MuscleSet
from workbench.muscles.transfer import element_centroids
from workbench.types import StrPath

#: capture radius (mm) of a bundle read from a ``.mac`` file when no set to replace gives one
DEFAULT_RADIUS_MM = 4.0


def save_fibre_set(muscles: MuscleSet, path: StrPath) -> Path:
    """Write a muscle set as JSON (atomically)."""
    p = Path(path)
    if p.suffix.lower() != ".json":
        raise InputError("fibre sets are saved as .json", str(p))
    return muscles.save(p)


def load_fibre_set(path: StrPath, like: MuscleSet | None = None) -> MuscleSet:
    """Read a fibre set (``.json`` or ArtiSynth ``.mac``); ``like`` gives radii and forces to a ``.mac``."""
    p = Path(path)
    if not p.is_file():
        raise InputError("no such fibre-set file", str(p))
    if p.suffix.lower() == ".mac":
        return read_fibers_mac(p, like)
    if p.suffix.lower() == ".json":
        return MuscleSet.load(p)
    raise InputError("a fibre set is a .json (workbench) or .mac (ArtiSynth Fibers.mac) file", str(p))


def read_fibers_mac(path: StrPath, like: MuscleSet | None = None) -> MuscleSet:
    """ArtiSynth's ``Fibers.mac`` with its folder's ``tongue.node`` and ``CreateMuscles.mac`` -> MuscleSet (mm)."""
    from workbench.anatomy import ansys
    from workbench.anatomy.artisynth import STYLOID_NODES, to_ras
    from workbench.muscles.bundles import split_name
    from workbench.muscles.catalogue import ARTISYNTH_TONGUE_FORCES

    p = Path(path)
    folder = p.parent
    node_file, names_file = folder / "tongue.node", folder / "CreateMuscles.mac"
    for need in (node_file, names_file):
        if not need.is_file():
            raise FormatError(f"a Fibers.mac needs {need.name} beside it (node positions, muscle names)", str(p))
    ids, xyz = ansys.read_nodes(node_file)
    position = {int(i): x for i, x in zip(ids, xyz)}
    for sid, (_, pos) in STYLOID_NODES.items():
        position.setdefault(sid, np.asarray(pos, dtype=np.float64))
    names = ansys.read_muscle_names(names_file)
    fibres = ansys.read_fibres(p)
    if len(fibres) != len(names):
        raise FormatError(f"{len(fibres)} fibre muscles but {len(names)} names in {names_file.name}", str(p))
    bundles = []
    for name, fib in zip(names, fibres):
        polylines = []
        for k, f in enumerate(fib):
            missing = [int(i) for i in f if int(i) not in position]
            if missing:
                raise FormatError(f"fibre {k} of {name} refers to unknown node ids {missing}", str(p))
            polylines.append(to_ras(np.array([position[int(i)] for i in f])) * 1e3)
        if like is not None and name in like.names:
            ref = like.bundle(name)
            radius, force = ref.radius, ref.max_force
        else:
            group, side = split_name(name)
            radius = DEFAULT_RADIUS_MM
            force = ARTISYNTH_TONGUE_FORCES.get(group, 0.0) * (0.5 if side else 1.0)
        try:
            bundles.append(FibreBundle(name, tuple(polylines), radius, force))
        except InputError as exc:
            raise FormatError(f"bundle {name}: {exc}", str(p)) from None
    return MuscleSet(tuple(bundles))


def check_fits(mesh: Mesh, muscles: MuscleSet, names: list[str] | None = None) -> None:
    """InputError naming the first fibre that does not come within its capture radius of the mesh.

    mesh: the model's mesh (the fibres' unit). names: the model's bundle names (default: any).
    """
    if names is not None:
        unknown = [n for n in muscles.names if n not in names]
        if unknown:
            raise InputError(f"bundle {unknown[0]} of the fibre set is not a bundle of the model", "fibres")
    cent = element_centroids(mesh)
    if len(cent) == 0:
        raise InputError("the mesh has no elements", "mesh")
    used = np.unique(np.concatenate([c.ravel() for c in mesh.cells.values()]))
    tree = cKDTree(np.vstack([cent, mesh.nodes[used]]))
    for b in muscles.bundles:
        for i, f in enumerate(b.fibres):
            length = float(np.linalg.norm(np.diff(f, axis=0), axis=1).sum())
            n = int(min(2000, max(8, np.ceil(4.0 * length / b.radius))))
            d = float(tree.query(resample(f, n))[0].min())
            if d > b.radius:
                raise InputError(
                    f"fibre {i} of {b.name} does not fit the mesh: it passes {d:.1f} from the nearest element "
                    f"node or centre, beyond its capture radius {b.radius:.1f} (mesh units)", "fibres")
