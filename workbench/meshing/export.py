"""Export of volumetric meshes: VTU (meshio) with cell data, and FEBio ``.feb`` model files.

Node positions are written as given (mm for meshing results, metres for FE models): pass ``unit`` to record it.
"""

from __future__ import annotations

import os
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from workbench.errors import InputError
from workbench.fem.mesh import CELL_TYPES, MESHIO_NAMES, Mesh
from workbench.types import StrPath

#: FEBio element type names.
FEBIO_NAMES = {"hex8": "hex8", "wedge6": "penta6", "pyr5": "pyra5", "tet4": "tet4"}


def _atomic_target(path: Path) -> tuple[int, str]:
    path.parent.mkdir(parents=True, exist_ok=True)
    return tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)


def write_vtu(mesh: Mesh, path: StrPath, cell_data: dict[str, np.ndarray] | None = None) -> Path:
    """Write ``mesh`` as VTK XML unstructured grid; ``cell_data`` name -> (n_elements,) or (n_elements, k)."""
    import meshio

    path = Path(path)
    data = {**mesh.cell_data, **(cell_data or {})}
    blocks, sl = [], mesh.element_slices()
    for t in CELL_TYPES:
        if t in mesh.cells:
            blocks.append((MESHIO_NAMES[t], mesh.cells[t]))
    cd = {}
    for name, values in data.items():
        values = np.asarray(values)
        if len(values) != mesh.n_elements:
            raise InputError(f"cell data {name!r} has {len(values)} values for {mesh.n_elements} elements", name)
        cd[name] = [values[sl[t]] for t in CELL_TYPES if t in mesh.cells]
    fd, tmp = _atomic_target(path)
    os.close(fd)
    try:
        meshio.write(tmp, meshio.Mesh(mesh.nodes, blocks, cell_data=cd), file_format="vtu")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def write_feb(
    mesh: Mesh,
    path: StrPath,
    *,
    element_sets: dict[str, np.ndarray] | None = None,
    node_sets: dict[str, np.ndarray] | None = None,
    material: dict[str, float] | None = None,
    title: str = "oral workbench model",
) -> Path:
    """Write a FEBio 4.0 model file: nodes, one element block per type, element and node sets, material.

    Parameters
    ----------
    element_sets: name -> global element indices (e.g. muscle bundles).
    node_sets: name -> node indices (e.g. jaw and hyoid attachments).
    material: Mooney-Rivlin parameters (c1, c2, k) and density; thesis tongue values by default (SI).
    """
    path = Path(path)
    mat = {"density": 1040.0, "c1": 1037.0, "c2": 0.0, "k": 103700.0}
    mat.update(material or {})
    root = ET.Element("febio_spec", version="4.0")
    ET.SubElement(root, "Module", type="solid")
    ET.SubElement(ET.SubElement(root, "Control"), "analysis").text = "STATIC"
    mats = ET.SubElement(root, "Material")
    m = ET.SubElement(mats, "material", id="1", name="tongue", type="Mooney-Rivlin")
    for k, v in mat.items():
        ET.SubElement(m, k).text = repr(float(v))
    geo = ET.SubElement(root, "Mesh")
    nodes_el = ET.SubElement(geo, "Nodes", name="all")
    for i, p in enumerate(mesh.nodes, start=1):
        ET.SubElement(nodes_el, "node", id=str(i)).text = ",".join(repr(float(c)) for c in p)
    eid = 1
    parts = []
    for t in CELL_TYPES:
        conn = mesh.cells.get(t)
        if conn is None:
            continue
        name = f"part_{t}"
        parts.append(name)
        block = ET.SubElement(geo, "Elements", type=FEBIO_NAMES[t], name=name)
        for row in conn:
            ET.SubElement(block, "elem", id=str(eid)).text = ",".join(str(int(n) + 1) for n in row)
            eid += 1
    for name, idx in (node_sets or {}).items():
        ns = ET.SubElement(geo, "NodeSet", name=name)
        ns.text = ",".join(str(int(i) + 1) for i in np.asarray(idx))
    for name, idx in (element_sets or {}).items():
        es = ET.SubElement(geo, "ElementSet", name=name)
        es.text = ",".join(str(int(i) + 1) for i in np.asarray(idx))
    domains = ET.SubElement(root, "MeshDomains")
    for name in parts:
        ET.SubElement(domains, "SolidDomain", name=name, mat="tongue")
    ET.indent(root)
    fd, tmp = _atomic_target(path)
    try:
        with os.fdopen(fd, "wb") as fh:
            ET.ElementTree(root).write(fh, encoding="ISO-8859-1", xml_declaration=True)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def save_mesh_npz(mesh: Mesh, path: StrPath) -> Path:
    """Write a mesh as ``.npz`` (nodes, one connectivity array per type, cell data as ``cd_<name>``)."""
    path = Path(path)
    arrays: dict[str, np.ndarray] = {"nodes": mesh.nodes}
    arrays.update({f"cells_{t}": c for t, c in mesh.cells.items()})
    arrays.update({f"cd_{k}": np.asarray(v) for k, v in mesh.cell_data.items()})
    fd, tmp = _atomic_target(path)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)  # type: ignore[arg-type]
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def load_mesh(path: StrPath) -> Mesh:
    """Read a mesh from ``.npz`` (as written by :func:`save_mesh_npz`) or any meshio volume format."""
    path = Path(path)
    if not path.exists():
        raise InputError("mesh file not found", path)
    if path.suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                cells = {k[6:]: z[k] for k in z.files if k.startswith("cells_")}
                cd = {k[3:]: z[k] for k in z.files if k.startswith("cd_")}
                return Mesh(z["nodes"], cells, cd)
        except (OSError, KeyError, ValueError) as exc:
            raise InputError(f"not a workbench mesh file: {exc}", path) from None
    import meshio

    try:
        m = meshio.read(path)
    except Exception as exc:  # meshio raises many types for bad files
        raise InputError(f"cannot read mesh: {exc}", path) from None
    back = {v: k for k, v in MESHIO_NAMES.items()}
    blocks: dict[str, list[np.ndarray]] = {}
    for block in m.cells:
        if block.type in back:
            blocks.setdefault(back[block.type], []).append(block.data)
    if not blocks:
        raise InputError("the file holds no hexahedra, wedges, pyramids or tetrahedra", path)
    return Mesh(m.points[:, :3], {t: np.vstack(c) for t, c in blocks.items()})
