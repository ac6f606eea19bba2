"""Export of volumetric meshes: VTU (meshio) with cell data, and FEBio ``.feb`` model files.

Node positions are written as given (mm for meshing results, metres for FE models): pass ``unit`` to record it.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from workbench.errors import InputError
from workbench.fem.mesh import CELL_TYPES, MESHIO_NAMES, Mesh
from workbench.fem.mesh_files import load_mesh as load_mesh  # re-exported: mesh files live in the FE core
from workbench.fem.mesh_files import save_mesh_npz as save_mesh_npz
from workbench.outputs import atomic_path
from workbench.types import StrPath

#: FEBio element type names.
FEBIO_NAMES = {"hex8": "hex8", "wedge6": "penta6", "pyr5": "pyra5", "tet4": "tet4"}

#: The thesis tongue (3.1): W = C10 (I1b - 3) + C20 (I1b - 3)^2 + kappa/2 (ln J)^2; Pa and kg/m^3.
DEFAULT_TONGUE_MATERIAL: dict[str, float] = {"c10": 1037.0, "c20": 486.0, "kappa": 103700.0, "bulk_log": 1.0,
                                             "density": 1040.0}

#: Material keys that are not constants of the passive strain energy (activation, damping): not written.
_NOT_PASSIVE = ("rayleigh_mass", "rayleigh_stiffness", "activation_stiffening")


def febio_material(material: dict[str, float]) -> tuple[str, dict[str, float]]:
    """The FEBio material type and parameters that hold the workbench's tongue material exactly.

    The workbench's law (:mod:`workbench.fem.materials`) is uncoupled: W = C10 (I1b - 3) + C01 (I2b - 3)
    + C11 (I1b - 3)(I2b - 3) + C20 (I1b - 3)^2 + C02 (I2b - 3)^2 + U(J), on the isochoric invariants.
    FEBio's uncoupled materials use U(J) = k/2 (ln J)^2, the workbench's ``bulk_log`` term. The mapping:

    * C01 = C11 = C02 = 0: FEBio ``"Yeoh"`` (W = c1 (I1b - 3) + c2 (I1b - 3)^2 + ..., uncoupled) with
      c1 = C10, c2 = C20, k = kappa (the tongue's C20 = 486 Pa is kept);
    * C20 = C11 = C02 = 0: FEBio ``"Mooney-Rivlin"`` (c1 I1b term, c2 the I2b term) with c1 = C10,
      c2 = C01, k = kappa.

    Anything else (C20 with C01, a C11 or C02 term, or the quadratic bulk term (J - 1)^2) has no exact
    FEBio counterpart and raises :class:`InputError` instead of being written approximately.

    Parameters
    ----------
    material: ``c10``, ``c01``, ``c11``, ``c20``, ``c02``, ``kappa`` (Pa), ``bulk_log`` (1: log, 0:
        quadratic), ``density`` (kg/m^3); absent coefficients are 0, ``bulk_log`` defaults to 1.

    Returns
    -------
    (FEBio material type name, parameter name -> value) in the file's order.
    """
    known = {"c10", "c01", "c11", "c20", "c02", "kappa", "bulk_log", "density", *_NOT_PASSIVE}
    unknown = sorted(set(material) - known)
    if unknown:
        raise InputError(f"material constants {unknown} have no FEBio counterpart here", "material")
    c = {k: float(material.get(k, 0.0)) for k in ("c10", "c01", "c11", "c20", "c02")}
    if "kappa" not in material or "density" not in material:
        raise InputError("the material needs kappa (Pa) and density (kg/m^3)", "material")
    kappa, density = float(material["kappa"]), float(material["density"])
    if not all(np.isfinite(v) for v in (*c.values(), kappa, density)):
        raise InputError("material constants must be finite", "material")
    if not float(material.get("bulk_log", 1.0)):
        raise InputError("FEBio's uncoupled materials use the bulk term k/2 (ln J)^2; the quadratic bulk term "
                         "kappa/2 (J - 1)^2 cannot be written exactly", "material")
    if c["c11"] or c["c02"] or (c["c20"] and c["c01"]):
        raise InputError(f"no FEBio material holds C10, C01, C11, C20, C02 = {list(c.values())} exactly "
                         "(Yeoh: C10 and C20; Mooney-Rivlin: C10 and C01)", "material")
    if c["c20"]:
        return "Yeoh", {"density": density, "c1": c["c10"], "c2": c["c20"], "k": kappa}
    return "Mooney-Rivlin", {"density": density, "c1": c["c10"], "c2": c["c01"], "k": kappa}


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
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        meshio.write(tmp, meshio.Mesh(mesh.nodes, blocks, cell_data=cd), file_format="vtu")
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
    material: the model's material constants (``c10``, ``c01``, ``c20``, ``kappa`` in Pa, ``bulk_log``,
        ``density`` in kg/m^3, the keys of ``TongueJawModel.material``); missing keys take the thesis
        tongue's values (C10 1037 Pa, C20 486 Pa, kappa 100 C10, log bulk term, 1040 kg/m^3). Written
        by :func:`febio_material`, which refuses constants FEBio cannot hold.
    """
    path = Path(path)
    mat = dict(DEFAULT_TONGUE_MATERIAL)
    mat.update(material or {})
    if "kappa" not in (material or {}) and "c10" in (material or {}):
        mat["kappa"] = 100.0 * float(mat["c10"])
    febio_type, params = febio_material(mat)
    root = ET.Element("febio_spec", version="4.0")
    ET.SubElement(root, "Module", type="solid")
    ET.SubElement(ET.SubElement(root, "Control"), "analysis").text = "STATIC"
    mats = ET.SubElement(root, "Material")
    m = ET.SubElement(mats, "material", id="1", name="tongue", type=febio_type)
    for k, v in params.items():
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
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        ET.ElementTree(root).write(fh, encoding="ISO-8859-1", xml_declaration=True)
    return path
