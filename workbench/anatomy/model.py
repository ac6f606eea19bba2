"""The generic tongue-jaw-hyoid model description and its file format.

A :class:`TongueJawModel` is a plain description (no solver state): the FE tongue mesh, its muscle bundles,
the nodes attached to the mandible and hyoid, the rigid bodies (mandible, hyoid, maxilla), the jaw-hyoid
axial muscles, the temporomandibular joints, exciters and named landmarks. All SI (metres, kilograms,
newtons) in the world frame RAS+ (``workbench/CONVENTIONS.md``); ``_L`` names lie at x < 0.

File format (a folder): ``model.json`` (``"format": "workbench.tongue_jaw_model"``, ``"version": 1``,
every scalar, name and small list) plus ``arrays.npz`` (the tongue nodes and cells, the rigid-body surfaces).
Arrays are saved uncompressed as float64 / int64 so a round trip is exact; no pickle.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from workbench.errors import FormatError, InputError
from workbench.fem.mesh import Mesh
from workbench.muscles.bundles import AxialMuscle, Bundle, Exciter
from workbench.outputs import atomic_path
from workbench.types import FloatArray, IntArray, StrPath

FORMAT = "workbench.tongue_jaw_model"
VERSION = 1

#: The default tongue material (thesis 3.1; ArtiSynth HexTongueDemo): Pa, kg/m^3, 1/s, s.
DEFAULT_MATERIAL: dict[str, float] = {
    "c10": 1037.0,
    "c20": 486.0,
    "kappa": 103700.0,  # 100 C10 (thesis); ArtiSynth's demo uses 10 C10 with hard incompressibility
    "bulk_log": 1.0,  # 1: kappa (ln J)^2 (thesis), 0: kappa/2 (J - 1)^2
    "density": 1040.0,
    "rayleigh_mass": 40.0,
    "rayleigh_stiffness": 0.03,
    "activation_stiffening": 9.0,
}


def mass_properties(vertices: np.ndarray, faces: np.ndarray, density: float) -> tuple[float, FloatArray, FloatArray]:
    """Mass, centre of mass and inertia tensor (about the centre of mass) of a closed surface.

    Divergence theorem over signed tetrahedra from the origin (exact for a closed, consistently oriented
    surface; the sign of an inward-oriented surface is corrected).

    Parameters
    ----------
    vertices: (n, 3) float, m. faces: (m, 3) int. density: kg/m^3.

    Returns
    -------
    (mass kg, com (3,) m, inertia (3, 3) kg m^2).
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    vol6 = np.einsum("ij,ij->i", a, np.cross(b, c))  # 6 x signed volume per tet
    vol = vol6.sum() / 6.0
    sign = 1.0 if vol >= 0 else -1.0
    vol6 = vol6 * sign
    vol = abs(vol)
    if vol <= 0:
        raise InputError("surface encloses no volume", "rigid body surface")
    com = ((a + b + c) * vol6[:, None]).sum(axis=0) / (24.0 * vol)
    # second moments  int x_i x_j dV over each tet (vertex 0 at the origin)
    s = a + b + c
    outer = (
        np.einsum("ni,nj->nij", a, a)
        + np.einsum("ni,nj->nij", b, b)
        + np.einsum("ni,nj->nij", c, c)
        + np.einsum("ni,nj->nij", s, s)
    )
    second = (outer * (vol6 / 120.0)[:, None, None]).sum(axis=0)  # int x x^T dV
    mass = density * vol
    second_c = density * second - mass * np.outer(com, com)
    inertia = np.trace(second_c) * np.eye(3) - second_c
    return float(mass), com, inertia


@dataclass(frozen=True, eq=False)
class RigidBodySpec:
    """A rigid body with its surface and mass properties.

    Attributes
    ----------
    name: ``"mandible"``, ``"hyoid"`` or ``"maxilla"`` (others allowed).
    vertices: (n, 3) float, m. faces: (m, 3) int (outward where closed).
    mass: kg. com: (3,) float, m. inertia: (3, 3) float, kg m^2 about the centre of mass.
    fixed: the body does not move (the maxilla, with the cranium).
    """

    name: str
    vertices: FloatArray
    faces: IntArray
    mass: float
    com: FloatArray
    inertia: FloatArray
    fixed: bool = False

    def __post_init__(self) -> None:
        v = np.asarray(self.vertices, dtype=np.float64)
        f = np.asarray(self.faces, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
            raise InputError(f"surface must be (n, 3) vertices and (m, 3) faces, got {v.shape}, {f.shape}", self.name)
        if len(f) and (f.min() < 0 or f.max() >= len(v)):
            raise InputError("faces refer to missing vertices", self.name)
        if not (self.mass > 0 and np.isfinite(self.mass)):
            raise InputError(f"mass must be positive, got {self.mass}", self.name)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        object.__setattr__(self, "com", np.asarray(self.com, dtype=np.float64).reshape(3))
        object.__setattr__(self, "inertia", np.asarray(self.inertia, dtype=np.float64).reshape(3, 3))

    @classmethod
    def from_surface(
        cls,
        name: str,
        vertices: np.ndarray,
        faces: np.ndarray,
        density: float = 2000.0,
        *,
        fixed: bool = False,
        mass: float | None = None,
    ) -> RigidBodySpec:
        """Mass properties from the surface at ``density``; if ``mass`` is given the inertia is rescaled to it.

        For open surfaces give ``mass``: the inertia then comes from the surface's enclosed volume estimate
        (its convex hull) scaled to ``mass``.
        """
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces, dtype=np.int64)
        try:
            m, com, inertia = mass_properties(v, f, density)
            closed = _is_closed(f)
        except InputError:
            m, com, inertia, closed = 0.0, v.mean(axis=0), np.eye(3), False
        if not closed:
            import trimesh

            hull = trimesh.Trimesh(v, f, process=False).convex_hull
            m, com, inertia = mass_properties(hull.vertices, hull.faces, density)
        if mass is not None:
            inertia = inertia * (mass / m)
            m = mass
        return cls(name, v, f, m, com, inertia, fixed)

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "mass": self.mass,
            "com": self.com.tolist(),
            "inertia": self.inertia.tolist(),
            "fixed": self.fixed,
        }


def _is_closed(faces: np.ndarray) -> bool:
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return bool(np.all(counts == 2))


@dataclass(frozen=True, eq=False)
class TMJSpec:
    """Temporomandibular joints: each condyle point slides on a curved articular path.

    The path lies in the sagittal plane through the condyle: starting at the condyle at rest, it goes
    forward (+y) by ``travel`` and down by ``drop`` as a cubic whose slopes at the ends are
    ``-tan(start_angle)`` and ``-tan(end_angle)`` (ArtiSynth's curvilinear TMJ: 12 mm, 5 mm, 40 deg, 10 deg).

    Attributes
    ----------
    body: the jaw body name. condyles: (2, 3) float, m, left (x < 0) then right condyle at rest.
    travel, drop: m. start_angle, end_angle: rad.
    """

    body: str = "mandible"
    condyles: FloatArray = field(default_factory=lambda: np.zeros((2, 3)))
    travel: float = 0.012
    drop: float = 0.005
    start_angle: float = float(np.deg2rad(40.0))
    end_angle: float = float(np.deg2rad(10.0))

    def __post_init__(self) -> None:
        c = np.asarray(self.condyles, dtype=np.float64)
        if c.shape != (2, 3):
            raise InputError(f"condyles must be (2, 3), got {c.shape}", "tmj")
        object.__setattr__(self, "condyles", c)
        if self.travel <= 0 or self.drop < 0:
            raise InputError("travel must be > 0 and drop >= 0", "tmj")

    def path_height(self, s: np.ndarray) -> tuple[FloatArray, FloatArray]:
        """Height of the path (m, relative to the condyle at rest) and its slope at forward distance ``s`` (m).

        Hermite cubic on [0, travel], extended linearly with the end slopes outside.
        """
        s = np.asarray(s, dtype=np.float64)
        L = self.travel
        m0, m1 = -np.tan(self.start_angle), -np.tan(self.end_angle)
        t = np.clip(s / L, 0.0, 1.0)
        h10, h01, h11 = t**3 - 2 * t**2 + t, -2 * t**3 + 3 * t**2, t**3 - t**2
        y = h10 * L * m0 - h01 * self.drop + h11 * L * m1
        dy = (3 * t**2 - 4 * t + 1) * m0 - (6 * t - 6 * t**2) * self.drop / L + (3 * t**2 - 2 * t) * m1
        y = np.where(s < 0, m0 * s, np.where(s > L, -self.drop + m1 * (s - L), y))
        dy = np.where(s < 0, m0, np.where(s > L, m1, dy))
        return y, dy

    def to_json(self) -> dict[str, Any]:
        return {
            "body": self.body,
            "condyles": self.condyles.tolist(),
            "travel": self.travel,
            "drop": self.drop,
            "start_angle": self.start_angle,
            "end_angle": self.end_angle,
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> TMJSpec:
        return cls(**{k: d[k] for k in cls.__dataclass_fields__ if k in d})


@dataclass(frozen=True, eq=False)
class TongueJawModel:
    """Generic tongue-jaw-hyoid model (SI, RAS+).

    Attributes
    ----------
    name: free text.
    mesh: tongue FE mesh, node positions in metres (VTK orderings, positive Jacobians).
    bundles: tuple of :class:`~workbench.muscles.bundles.Bundle` (fibres index ``mesh`` nodes).
    attachments: body name -> (k,) int node indices attached to that body (``"mandible"``, ``"hyoid"``).
    bodies: tuple of :class:`RigidBodySpec`.
    jaw_muscles: tuple of :class:`~workbench.muscles.bundles.AxialMuscle`.
    disabled_muscles: names of jaw muscles kept for reference but not built (e.g. GH, AM, PM, which the
        tongue's GH and MH bundles replace in the coupled model).
    tmj: :class:`TMJSpec` or ``None``.
    exciters: tuple of :class:`~workbench.muscles.bundles.Exciter`.
    landmarks: name -> (body name or ``"tongue"``, (3,) float position at rest, m); e.g. the incisors.
    contour_nodes: (c,) int, mid-sagittal contour nodes of the tongue in order (tip to base).
    material: tongue material constants (see :data:`DEFAULT_MATERIAL`).
    metadata: JSON-serialisable provenance (source files, frame conversion).
    """

    name: str
    mesh: Mesh
    bundles: tuple[Bundle, ...]
    attachments: dict[str, IntArray]
    bodies: tuple[RigidBodySpec, ...]
    jaw_muscles: tuple[AxialMuscle, ...] = ()
    disabled_muscles: tuple[str, ...] = ()
    tmj: TMJSpec | None = None
    exciters: tuple[Exciter, ...] = ()
    landmarks: dict[str, tuple[str, FloatArray]] = field(default_factory=dict)
    contour_nodes: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    material: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_MATERIAL))
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n_nodes, n_el = self.mesh.n_nodes, self.mesh.n_elements
        names = [b.name for b in self.bundles]
        if len(set(names)) != len(names):
            raise InputError("bundle names must be unique", "bundles")
        for b in self.bundles:
            if len(b.elements) and b.elements.max() >= n_el:
                raise InputError(f"bundle {b.name} refers to element {b.elements.max()} of {n_el}", "bundles")
            for f in b.fibres:
                if f.max() >= n_nodes:
                    raise InputError(f"bundle {b.name} fibre refers to node {f.max()} of {n_nodes}", "bundles")
        att = {}
        for k, v in self.attachments.items():
            a = np.asarray(v, dtype=np.int64).reshape(-1)
            if len(a) and (a.min() < 0 or a.max() >= n_nodes):
                raise InputError(f"attachment nodes of {k} outside 0..{n_nodes - 1}", "attachments")
            att[k] = a
        object.__setattr__(self, "attachments", att)
        body_names = {b.name for b in self.bodies}
        for k in att:
            if k not in body_names:
                raise InputError(f"attachments to unknown body {k!r}", "attachments")
        for m in self.jaw_muscles:
            for bn in (m.origin_body, m.insertion_body):
                if bn not in body_names:
                    raise InputError(f"jaw muscle {m.name} refers to unknown body {bn!r}", "jaw_muscles")
        object.__setattr__(self, "contour_nodes", np.asarray(self.contour_nodes, dtype=np.int64).reshape(-1))
        lm = {k: (str(b), np.asarray(p, dtype=np.float64).reshape(3)) for k, (b, p) in self.landmarks.items()}
        object.__setattr__(self, "landmarks", lm)

    # ------------------------------------------------------------------ queries
    def bundle(self, name: str) -> Bundle:
        for b in self.bundles:
            if b.name == name:
                return b
        raise InputError(f"no bundle {name!r}; known: {', '.join(b.name for b in self.bundles)}", "bundle")

    def body(self, name: str) -> RigidBodySpec:
        for b in self.bodies:
            if b.name == name:
                return b
        raise InputError(f"no rigid body {name!r}; known: {', '.join(b.name for b in self.bodies)}", "body")

    def jaw_muscle(self, name: str) -> AxialMuscle:
        for m in self.jaw_muscles:
            if m.name == name:
                return m
        raise InputError(f"no jaw muscle {name!r}", "jaw_muscle")

    def exciter(self, name: str) -> Exciter:
        for e in self.exciters:
            if e.name == name:
                return e
        raise InputError(f"no exciter {name!r}; known: {', '.join(e.name for e in self.exciters)}", "exciter")

    @property
    def active_jaw_muscles(self) -> tuple[AxialMuscle, ...]:
        return tuple(m for m in self.jaw_muscles if m.name not in self.disabled_muscles)

    def with_exciters(self, exciters: Iterable[Exciter]) -> TongueJawModel:
        return replace(self, exciters=tuple(exciters))

    def with_bundles(self, bundles: Sequence[Bundle]) -> TongueJawModel:
        return replace(self, bundles=tuple(bundles))

    def summary(self) -> dict[str, Any]:
        """Counts and sizes for ``workbench model info``."""
        from workbench.anatomy.geometry import mesh_volume

        return {
            "name": self.name,
            "nodes": self.mesh.n_nodes,
            "elements": self.mesh.counts(),
            "volume_cm3": mesh_volume(self.mesh) * 1e6,
            "bundles": {b.name: {"elements": len(b.elements), "fibres": b.n_fibres, "max_force_N": b.max_force}
                        for b in self.bundles},
            "attachments": {k: len(v) for k, v in self.attachments.items()},
            "bodies": {b.name: {"mass_kg": b.mass, "fixed": b.fixed, "vertices": len(b.vertices)} for b in self.bodies},
            "jaw_muscles": [m.name for m in self.active_jaw_muscles],
            "disabled_muscles": list(self.disabled_muscles),
            "exciters": len(self.exciters),
            "landmarks": sorted(self.landmarks),
        }

    # ------------------------------------------------------------------ file format
    def save(self, directory: StrPath) -> Path:
        """Write ``model.json`` + ``arrays.npz`` into ``directory`` (created); returns the folder."""
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, np.ndarray] = {"mesh_nodes": self.mesh.nodes}
        for t, c in self.mesh.cells.items():
            arrays[f"mesh_cells_{t}"] = c
        for k, v in self.mesh.cell_data.items():
            arrays[f"mesh_data_{k}"] = np.asarray(v)
        for b in self.bodies:
            arrays[f"body_{b.name}_vertices"] = b.vertices
            arrays[f"body_{b.name}_faces"] = b.faces
        doc = {
            "format": FORMAT,
            "version": VERSION,
            "name": self.name,
            "units": "SI (m, kg, s, N)",
            "frame": "RAS+",
            "mesh": {"cell_types": list(self.mesh.cells), "cell_data": list(self.mesh.cell_data)},
            "bundles": [b.to_json() for b in self.bundles],
            "attachments": {k: v.tolist() for k, v in self.attachments.items()},
            "bodies": [b.to_json() for b in self.bodies],
            "jaw_muscles": [m.to_json() for m in self.jaw_muscles],
            "disabled_muscles": list(self.disabled_muscles),
            "tmj": None if self.tmj is None else self.tmj.to_json(),
            "exciters": [e.to_json() for e in self.exciters],
            "landmarks": {k: {"body": b, "position": p.tolist()} for k, (b, p) in self.landmarks.items()},
            "contour_nodes": self.contour_nodes.tolist(),
            "material": self.material,
            "metadata": self.metadata,
        }
        _atomic_write(out / "arrays.npz", lambda fh: np.savez(fh, **arrays))  # type: ignore[arg-type]
        _atomic_write(out / "model.json", lambda fh: fh.write(json.dumps(doc, indent=1).encode()))
        return out

    @classmethod
    def load(cls, directory: StrPath) -> TongueJawModel:
        """Read a model folder written by :meth:`save`."""
        d = Path(directory)
        jpath, apath = d / "model.json", d / "arrays.npz"
        if not jpath.is_file() or not apath.is_file():
            raise FormatError("not a workbench model folder (needs model.json and arrays.npz)", d)
        try:
            doc = json.loads(jpath.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise FormatError(f"cannot parse: {exc}", jpath) from None
        if doc.get("format") != FORMAT:
            raise FormatError(f"format is {doc.get('format')!r}, expected {FORMAT!r}", jpath)
        if not isinstance(doc.get("version"), int) or doc["version"] > VERSION:
            raise FormatError(f"version {doc.get('version')!r} is not supported (this workbench reads <= {VERSION})", jpath)
        try:
            with np.load(apath, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except (OSError, ValueError) as exc:
            raise FormatError(f"cannot read arrays: {exc}", apath) from None
        try:
            cells = {t: arrays[f"mesh_cells_{t}"] for t in doc["mesh"]["cell_types"]}
            cdata = {k: arrays[f"mesh_data_{k}"] for k in doc["mesh"]["cell_data"]}
            mesh = Mesh(arrays["mesh_nodes"], cells, cdata)
            bodies = tuple(
                RigidBodySpec(
                    b["name"],
                    arrays[f"body_{b['name']}_vertices"],
                    arrays[f"body_{b['name']}_faces"],
                    float(b["mass"]),
                    b["com"],
                    b["inertia"],
                    bool(b["fixed"]),
                )
                for b in doc["bodies"]
            )
            return cls(
                name=doc["name"],
                mesh=mesh,
                bundles=tuple(Bundle.from_json(b) for b in doc["bundles"]),
                attachments={k: np.asarray(v, dtype=np.int64) for k, v in doc["attachments"].items()},
                bodies=bodies,
                jaw_muscles=tuple(AxialMuscle.from_json(m) for m in doc["jaw_muscles"]),
                disabled_muscles=tuple(doc.get("disabled_muscles", ())),
                tmj=None if doc.get("tmj") is None else TMJSpec.from_json(doc["tmj"]),
                exciters=tuple(Exciter.from_json(e) for e in doc.get("exciters", [])),
                landmarks={k: (v["body"], np.asarray(v["position"])) for k, v in doc.get("landmarks", {}).items()},
                contour_nodes=np.asarray(doc.get("contour_nodes", []), dtype=np.int64),
                material={k: float(v) for k, v in doc.get("material", DEFAULT_MATERIAL).items()},
                metadata=doc.get("metadata", {}),
            )
        except KeyError as exc:
            raise FormatError(f"missing entry {exc.args[0]!r}", d) from None


def _atomic_write(path: Path, write: Any) -> None:
    """``write(fh)`` into a binary file that replaces ``path`` whole (:func:`workbench.outputs.atomic_path`)."""
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        write(fh)


def save(model: TongueJawModel, directory: StrPath) -> Path:
    return model.save(directory)


def load(directory: StrPath) -> TongueJawModel:
    return TongueJawModel.load(directory)
