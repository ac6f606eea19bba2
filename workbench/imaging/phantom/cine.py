"""A dynamic (cine MRI) phantom subject: tongue and jaw moved by a forward FE simulation of a known
activation pattern, imaged frame by frame the way cine MRI is acquired.

Truth (:func:`simulate_cine`): the coupled tongue-jaw-hyoid model (:func:`workbench.anatomy.build.build_fe`
on :func:`workbench.anatomy.generic.default_model`, the subject model here; SI inside, mm outside)
is driven by :data:`CINE_PATTERN` (Gaussian activation bumps of tongue exciters and jaw muscles, peaks at
the frames of the sounds of a /@-gis/-like utterance) with backward-Euler steps of ``h`` = 10 ms; node
positions and the bones' rigid poses are interpolated linearly to the frame times (26 frames, 36 ms apart:
0.9 s). Per frame it gives the tongue surface (the FE mesh's boundary, its nodes at that frame), the
mandible and hyoid surfaces (rigidly moved), the label map and the activations.

Images (:func:`render_frame`, :func:`acquire_frame`): the label map on a fine isotropic grid
(``FINE_MM``) gets T2-like intensities (:data:`INTENSITY`: soft tissue around, tongue muscle darker,
bone dark, air black; the air is the built-in airway of the model, :func:`workbench.acoustics.airway.airway_for_model`,
minus the tongue and bones), then one sagittal multi-slice stack per frame: every slice the exact mean of
the object over its slab (``THICKNESS_MM`` thick and apart), in-plane 2 x 2 block means
(``INPLANE_MM``), Rician noise from the frame's own generator (seeded by the subject seed and the frame).

Displacement field (:func:`displacement_fields`): relative to frame 0 on a ``FIELD_MM`` grid, in the
inverse module's NPZ format (``fields`` (T, I, J, K, 3) mm, ``affine``, ``times``; plus ``inside``
(I, J, K) bool, the grid points inside the tongue at frame 0): inside the tongue the node displacements
interpolated linearly (barycentric in the Delaunay tetrahedra of the frame-0 nodes), inside the mandible and hyoid their rigid motion,
elsewhere the nearest tongue node's.

Label values: 0 background soft tissue, 1 tongue, 2 mandible, 3 hyoid, 4 maxilla, 5 air.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from workbench.errors import InputError
from workbench.imaging.volume import Volume

N_FRAMES = 26
FRAME_INTERVAL = 0.036  #: s, TR of the thesis' cine acquisition
INPLANE_MM = 1.875
THICKNESS_MM = 6.0
FINE_MM = INPLANE_MM / 2
FIELD_MM = 2.0
#: frames of the sounds @, g, i, s of the utterance
SOUND_FRAMES = {"@": 8, "g": 12, "i": 16, "s": 21}
#: control -> (peak activation, frame of the peak, width in frames); tongue exciters and jaw muscles
CINE_PATTERN: dict[str, tuple[float, float, float]] = {
    "HG": (0.04, 8.0, 2.5),  # slight retraction at /@/
    "AD": (0.06, 8.0, 3.0),  # jaw opening at /@/
    "STY": (0.10, 12.0, 2.5),  # dorsum up and back for /g/
    "GGP": (0.15, 16.0, 3.0),  # tongue body forward and up for /i/
    "AT": (0.05, 18.0, 2.5),  # jaw closing towards /i/ and /s/
    "SL": (0.08, 21.0, 2.0),  # tip up for /s/
}
LABELS = {0: "soft tissue", 1: "tongue", 2: "mandible", 3: "hyoid", 4: "maxilla", 5: "air"}
TONGUE, MANDIBLE, HYOID, MAXILLA, AIR = 1, 2, 3, 4, 5
#: label -> noise-free intensity (fat-free soft tissue = 0.6)
INTENSITY = {0: 0.6, TONGUE: 0.35, MANDIBLE: 0.12, HYOID: 0.12, MAXILLA: 0.12, AIR: 0.0}
NOISE_SIGMA = 0.025


def activation_pattern(t: np.ndarray, pattern: dict[str, tuple[float, float, float]],
                       frame_interval: float = FRAME_INTERVAL) -> dict[str, np.ndarray]:
    """Control -> activation (same shape as ``t`` s): Gaussian bumps peak * exp(-((t/dt - f)/w)^2 / 2)."""
    tt = np.asarray(t, dtype=np.float64)
    return {k: p * np.exp(-0.5 * ((tt / frame_interval - f) / w) ** 2) for k, (p, f, w) in pattern.items()}


@dataclass(frozen=True, eq=False)
class CineTruth:
    """The simulated motion.

    times: (F,) s, frame times from 0; step_times: (S + 1,) s; activations: control -> (S + 1,) at the
    steps (the control of the step that ends there); frame_activations: control -> (F,), the pattern at the
    frame times; nodes: (F, n, 3) float mm, FE nodes at the frames;
    tongue_faces: (t, 3) int, outward boundary triangles of the tongue mesh; rest_bodies: name ->
    (vertices (m, 3) mm, faces (k, 3)) at rest; poses: name -> (R (F, 3, 3), t (F, 3) mm) mapping rest
    points to the frame (x = R X + t); airway: closed airway surface (vertices mm, faces), fixed;
    seconds: wall clock of the build and the simulation.
    """

    times: np.ndarray
    step_times: np.ndarray
    activations: dict[str, np.ndarray]
    frame_activations: dict[str, np.ndarray]
    nodes: np.ndarray
    tongue_faces: np.ndarray
    rest_bodies: dict[str, tuple[np.ndarray, np.ndarray]]
    poses: dict[str, tuple[np.ndarray, np.ndarray]]
    airway: tuple[np.ndarray, np.ndarray]
    seconds: float

    @property
    def n_frames(self) -> int:
        return int(self.times.size)

    def tongue_surface(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """Vertices (n, 3) mm (all FE nodes; the faces use the boundary ones) and faces of the tongue."""
        return self.nodes[frame], self.tongue_faces

    def body_surface(self, name: str, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """Vertices (m, 3) mm and faces of a bone at ``frame``."""
        v, f = self.rest_bodies[name]
        r, t = self.poses[name]
        return v @ r[frame].T + t[frame], f


def simulate_cine(*, n_frames: int = N_FRAMES, frame_interval: float = FRAME_INTERVAL, h: float = 0.01,
                  pattern: dict[str, tuple[float, float, float]] | None = None,
                  progress: Callable[[float], None] | None = None) -> CineTruth:
    """Forward FE simulation of ``pattern`` (default :data:`CINE_PATTERN`) on the coupled generic model."""
    from workbench.acoustics.airvolume import close_airway
    from workbench.acoustics.airway import airway_for_model
    from workbench.anatomy.build import build_fe
    from workbench.anatomy.generic import default_model
    from workbench.anatomy.geometry import boundary_triangles
    from workbench.fem import step

    if n_frames < 2:
        raise InputError(f"needs at least 2 frames, got {n_frames}", "n_frames")
    if not (frame_interval > 0 and h > 0 and h <= frame_interval):
        raise InputError(f"needs 0 < h <= frame interval, got h = {h}, interval = {frame_interval}", "h")
    pat = CINE_PATTERN if pattern is None else pattern
    t0 = time.perf_counter()
    model = default_model()
    fe, handles = build_fe(model, bones="coupled")
    unknown = [c for c in pat if c not in fe.control_names]
    if unknown:
        raise InputError(f"the model has no control(s) {unknown}", "pattern")
    duration = (n_frames - 1) * frame_interval
    n_steps = int(np.ceil(duration / h - 1e-9))
    step_times = h * np.arange(n_steps + 1)
    acts = activation_pattern(step_times, pat, frame_interval)
    names = [b for b in ("mandible", "hyoid", "maxilla") if b in handles.body_names]
    xs = [fe.state.x.copy()]
    rs = {b: [np.eye(3)] for b in names}
    ts = {b: [np.zeros(3)] for b in names}
    for n in range(n_steps):
        step(fe, h, {c: float(v[n + 1]) for c, v in acts.items()})
        xs.append(fe.state.x.copy())
        for b in names:
            r, t = handles.body_transform(fe, b)
            rs[b].append(np.asarray(r, dtype=float).copy())
            ts[b].append(np.asarray(t, dtype=float).copy())
        if progress is not None:
            progress((n + 1) / n_steps)
    times = frame_interval * np.arange(n_frames)
    nodes = _at(np.asarray(xs) * 1e3, step_times, times)
    poses: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for b in names:
        r = _at(np.asarray(rs[b]), step_times, times)
        u, _, vt = np.linalg.svd(r)  # back onto rotations after the linear interpolation
        poses[b] = (u @ vt, _at(np.asarray(ts[b]) * 1e3, step_times, times))
    rest: dict[str, tuple[np.ndarray, np.ndarray]] = {b.name: (np.asarray(b.vertices, dtype=float) * 1e3, np.asarray(b.faces, dtype=np.int64))
            for b in model.bodies if b.name in names}
    closed = close_airway(airway_for_model(model))
    return CineTruth(times, step_times, acts, activation_pattern(times, pat, frame_interval),
                     nodes, np.asarray(boundary_triangles(model.mesh), dtype=np.int64), rest, poses,
                     (closed.vertices * 1e3, np.asarray(closed.faces, dtype=np.int64)), time.perf_counter() - t0)


def _at(values: np.ndarray, step_times: np.ndarray, times: np.ndarray) -> np.ndarray:
    """(F, ...) values at ``times`` from (S + 1, ...) at ``step_times`` (linear in between)."""
    flat = values.reshape(values.shape[0], -1)
    idx = np.clip(np.searchsorted(step_times, times, side="right") - 1, 0, len(step_times) - 2)
    w = ((times - step_times[idx]) / (step_times[idx + 1] - step_times[idx]))[:, None]
    out = flat[idx] * (1.0 - w) + flat[idx + 1] * w
    return out.reshape(times.size, *values.shape[1:])


def fine_grid(truth: CineTruth, spacing: float = FINE_MM, margin: float = 12.0) -> tuple[np.ndarray, tuple[int, int, int]]:
    """Affine (4, 4) and shape of the isotropic grid (``spacing`` mm) covering the tongue, mandible and
    hyoid at every frame with ``margin`` mm around; the shape is even along y and z (for 2 x 2 blocks)."""
    pts = [truth.nodes.reshape(-1, 3)]
    for b in ("mandible", "hyoid"):
        if b in truth.rest_bodies:
            pts += [truth.body_surface(b, f)[0] for f in (0, truth.n_frames - 1)]
    allp = np.concatenate(pts)
    lo = allp.min(axis=0) - margin
    hi = allp.max(axis=0) + margin
    n = np.ceil((hi - lo) / spacing).astype(int) + 1
    n[1:] += n[1:] % 2
    aff = np.diag([spacing, spacing, spacing, 1.0])
    aff[:3, 3] = lo
    return aff, (int(n[0]), int(n[1]), int(n[2]))


def truth_labels(truth: CineTruth, frame: int, affine: np.ndarray, shape: tuple[int, int, int]) -> np.ndarray:
    """(I, J, K) uint8 label map of ``frame`` (values in :data:`LABELS`); later structures win in the
    order air, maxilla, hyoid, mandible, tongue."""
    from workbench.geometry import rasterize_surface

    lab = np.zeros(shape, dtype=np.uint8)
    lab[rasterize_surface(*truth.airway, affine, shape)] = AIR
    for code, name in ((MAXILLA, "maxilla"), (HYOID, "hyoid"), (MANDIBLE, "mandible")):
        if name in truth.rest_bodies:
            lab[rasterize_surface(*truth.body_surface(name, frame), affine, shape)] = code
    lab[rasterize_surface(*truth.tongue_surface(frame), affine, shape)] = TONGUE
    return lab


def acquire_frame(labels: np.ndarray, affine: np.ndarray, rng: np.random.Generator | None, *,
                  thickness: float = THICKNESS_MM, sigma: float = NOISE_SIGMA) -> Volume:
    """One sagittal cine stack from a fine label map (I, J, K) on ``affine`` (isotropic, axis-aligned):
    intensities by :data:`INTENSITY`, slabs ``thickness`` mm along x (as far apart), 2 x 2 in-plane block
    means, Rician noise of ``sigma`` when ``rng`` is given. Returns the stack as a Volume (float32)."""
    lut = np.zeros(256, dtype=np.float32)
    for code, value in INTENSITY.items():
        lut[code] = value
    return acquire_image(lut[labels], affine, rng, thickness=thickness, sigma=sigma)


def acquire_image(image: np.ndarray, affine: np.ndarray, rng: np.random.Generator | None, *, axis: int = 0,
                  thickness: float = THICKNESS_MM, sigma: float = NOISE_SIGMA,
                  metadata: dict[str, object] | None = None) -> Volume:
    """One multi-slice stack of a fine object ``image`` (I, J, K) float32 on ``affine`` (isotropic,
    axis-aligned): slabs ``thickness`` mm along grid ``axis`` (0 sagittal, 1 coronal, 2 axial; as far
    apart, each slice the exact mean of the object over its slab), 2 x 2 in-plane block means, Rician
    noise of ``sigma`` when ``rng`` is given. Returns the stack as a Volume (float32), by default with
    the cine stack's metadata."""
    from workbench.imaging.phantom.render import rician, slab_average, slice_positions

    if axis not in (0, 1, 2):
        raise InputError(f"the slice axis must be 0, 1 or 2, got {axis}", "axis")
    spacing = float(affine[0, 0])
    img = np.asarray(image, dtype=np.float32)
    centres = slice_positions(img.shape[axis], spacing, thickness)
    slab = np.moveaxis(slab_average(img, axis, centres, thickness / spacing), axis, 0)
    j, k = slab.shape[1] // 2, slab.shape[2] // 2
    data = slab[:, : 2 * j, : 2 * k].reshape(slab.shape[0], j, 2, k, 2).mean(axis=(2, 4))
    if rng is not None and sigma > 0:
        data = rician(data, sigma, rng)
    data = np.moveaxis(data, 0, axis)
    diag = [2 * spacing] * 3
    diag[axis] = thickness
    off = np.full(3, 0.5 * spacing)
    off[axis] = centres[0] * spacing
    aff = np.diag([*diag, 1.0])
    aff[:3, 3] = affine[:3, 3] + off
    meta: dict[str, object] = ({"modality": "MR", "kind": "cine stack", "orientation": "sagittal",
                                "slice_thickness_mm": thickness} if metadata is None else dict(metadata))
    return Volume(data.astype(np.float32), aff, meta)


def node_grid(rest: np.ndarray, spacing: float, margin: float
              ) -> tuple[np.ndarray, tuple[int, int, int], np.ndarray]:
    """A regular grid around nodes ``rest`` (n, 3) mm: its affine (4, 4) (isotropic ``spacing`` mm, the
    nodes' box grown by ``margin`` mm), shape (I, J, K) and its points (I*J*K, 3) mm in C order."""
    lo = rest.min(axis=0) - margin
    shape = tuple(int(s) for s in np.ceil((rest.max(axis=0) + margin - lo) / spacing).astype(int) + 1)
    aff = np.diag([spacing, spacing, spacing, 1.0])
    aff[:3, 3] = lo
    ijk = np.stack(np.meshgrid(*[np.arange(s) for s in shape], indexing="ij"), -1).reshape(-1, 3)
    return aff, shape, ijk * spacing + lo  # type: ignore[return-value]


def delaunay_weights(rest: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Barycentric interpolation of node values at ``points`` (m, 3) mm in the Delaunay tetrahedra of
    ``rest`` (n, 3) mm: ``found`` (m,) bool (inside the nodes' hull), and for the found points the
    tetrahedra's node indices (k, 4) and weights (k, 4)."""
    from scipy.spatial import Delaunay

    tri = Delaunay(rest)
    simplex = tri.find_simplex(points)
    found = simplex >= 0
    tr = tri.transform[simplex[found]]  # (k, 4, 3)
    b = np.einsum("mij,mj->mi", tr[:, :3], points[found] - tr[:, 3])
    weights = np.column_stack([b, 1.0 - b.sum(axis=1)])
    return found, tri.simplices[simplex[found]], weights


def displacement_fields(truth: CineTruth, spacing: float = FIELD_MM,
                        margin: float = 4.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fields (F, I, J, K, 3) float32 mm relative to frame 0, grid affine (4, 4) and ``inside`` (I, J, K)
    bool (grid points inside the frame-0 tongue); see the module docstring."""
    from scipy.spatial import cKDTree

    from workbench.geometry import rasterize_surface

    rest = truth.nodes[0]
    aff, shape, grid = node_grid(rest, spacing, margin)
    inside = rasterize_surface(rest, truth.tongue_faces, aff, shape)  # type: ignore[arg-type]
    ins = inside.reshape(-1)
    bones = {}
    for name in ("mandible", "hyoid"):
        if name in truth.rest_bodies:
            m = rasterize_surface(*truth.rest_bodies[name], aff, shape).reshape(-1) & ~ins  # type: ignore[arg-type]
            bones[name] = m
    _, nn = cKDTree(rest).query(grid)
    # barycentric weights of the inside points in the Delaunay tetrahedra of the frame-0 nodes (once)
    found, verts, weights = delaunay_weights(rest, grid[ins])
    lin = np.flatnonzero(ins)[found]
    fields = np.zeros((truth.n_frames, *shape, 3), dtype=np.float32)
    for f in range(1, truth.n_frames):
        disp = truth.nodes[f] - rest
        u = disp[nn]
        u[lin] = np.einsum("mk,mkc->mc", weights, disp[verts])
        for name, m in bones.items():
            r, t = truth.poses[name]
            u[m] = grid[m] @ r[f].T + t[f] - grid[m]
        fields[f] = u.reshape(*shape, 3)
    return fields, aff, inside
