"""A second, independent generator of tongue MRI subjects, kept for held-out evaluation only.

It shares no code with :mod:`workbench.imaging.phantom` (the project's own cohort generator): another
tongue shape family (a bent superellipsoid body with a separate root and a tapered tip, low-order surface
ripples), its own surroundings and their intensities, its own placement in the scanner and its own image
model. No setting of the engine was ever chosen on its images; it exists so the segmentation can be
reported on subjects it was not tuned on.

Head frame, mm: x left to right, y posterior to anterior, z inferior to superior, the tongue body's centre
at the origin. The image grid is axis-aligned in the world (RAS mm); the head sits in it under a random
rotation and translation.

Neighbours that look like the tongue (the hard part of real tongue MRI):
- the floor-of-mouth muscles under the tongue, 4-9 % darker, with a fat plane between that is 0-1.5 mm
  thick and vanishes in places;
- the sublingual glands beside the tongue's underside, 4-10 % brighter;
- the soft palate resting on the back of the dorsum, within 5 % of the tongue's intensity.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage

#: tissue intensities relative to the tongue's (T2-weighted-like: fat bright, bone and air dark)
BASE_INTENSITY = 600.0


@dataclass
class HeldoutSubject:
    """image (nx, ny, nz) float32 and label (nx, ny, nz) uint8 on ``affine`` (4, 4; voxel -> world mm);
    the true tongue surface ``vertices`` (n, 3) world mm, ``faces`` (m, 3); the drawn ``parameters``."""

    image: np.ndarray
    label: np.ndarray
    affine: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray
    parameters: dict[str, float]


def _rotation(rx: float, ry: float, rz: float) -> np.ndarray:
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    a = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    b = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    c = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return c @ b @ a  # type: ignore[no-any-return]


def _smooth_union(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b * (1 - h) + a * h - k * h * (1 - h)  # type: ignore[no-any-return]


def _smooth_intersection(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    return -_smooth_union(-a, -b, k)


def _ellipsoid(p: np.ndarray, c: tuple[float, float, float], r: tuple[float, float, float]) -> np.ndarray:
    """Approximate signed distance (mm) of points p (..., 3) to an axis-aligned ellipsoid."""
    q = (p - np.asarray(c)) / np.asarray(r)
    return (np.linalg.norm(q, axis=-1) - 1.0) * float(np.min(r))  # type: ignore[no-any-return]


def tongue_field(p: np.ndarray, g: dict[str, float]) -> np.ndarray:
    """Approximate signed distance (mm, < 0 inside) of head-frame points p (..., 3) to the tongue."""
    ax, ay, az, n = g["ax"], g["ay"], g["az"], g["exponent"]
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    # the dorsum arches: front and back lower than the middle; the tip narrows
    zb = z + g["bend"] * az * (y / ay) ** 2
    taper = 1.0 - g["taper"] * np.clip(y / ay, 0.0, 1.0) ** 2
    q = np.stack([x / (ax * taper), y / ay, zb / az], axis=-1)
    body = (np.sum(np.abs(q) ** n, axis=-1) ** (1.0 / n) - 1.0) * min(ax, ay, az)
    root = _ellipsoid(p, (0.0, -0.45 * ay, -0.75 * az), (0.62 * ax, 0.5 * ay, 0.85 * az))
    f = _smooth_union(body, root, 6.0)
    # the underside is cut flat where the floor of the mouth holds it
    f = _smooth_intersection(f, -(z + g["floor"] * az), 4.0)
    # low-order ripples of the surface
    u = p / np.array([ax, ay, az])
    ripple = np.zeros_like(f)
    for k in range(4):
        w = np.array([g[f"w{k}x"], g[f"w{k}y"], g[f"w{k}z"]])
        ripple += np.cos(u @ w * np.pi + g[f"phi{k}"])
    return f + g["ripple_mm"] * ripple / 2.0  # type: ignore[no-any-return]


def draw_parameters(seed: int) -> dict[str, float]:
    """The subject's random shape, surroundings, pose and image parameters."""
    rng = np.random.default_rng(7_340_000 + seed)
    u = rng.uniform
    g = {"ax": u(22, 28), "ay": u(29, 37), "az": u(16, 21), "exponent": u(2.2, 3.2), "bend": u(0.15, 0.35),
         "taper": u(0.2, 0.4), "floor": u(1.1, 1.4), "ripple_mm": u(1.0, 2.5)}
    for k in range(4):
        w = rng.normal(size=3)
        w *= u(1.0, 2.5) / np.linalg.norm(w)
        g.update({f"w{k}x": w[0], f"w{k}y": w[1], f"w{k}z": w[2], f"phi{k}": u(0, 2 * np.pi)})
    g.update({
        "fom_ratio": u(0.91, 0.96), "fom_thickness": u(6.0, 10.0), "fat_plane_mm": u(0.0, 1.5),
        "gland_ratio": u(1.04, 1.10), "velum_ratio": u(0.95, 1.03), "velum_gap_mm": u(0.0, 2.0),
        "air_gap_mm": u(0.5, 6.0), "pharynx_radius": u(6.0, 9.0),
        "rx": np.deg2rad(u(-12, 12)), "ry": np.deg2rad(u(-12, 12)), "rz": np.deg2rad(u(-12, 12)),
        "tx": u(-20, 20), "ty": u(-20, 20), "tz": u(-20, 20),
        "noise": u(0.025, 0.05), "bias": u(0.08, 0.2), "psf_mm": u(0.6, 1.0),
    })
    return g


def _paint(p: np.ndarray, g: dict[str, float], rng: np.random.Generator, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free intensity and tongue field on head-frame points p (nx, ny, nz, 3)."""
    ax, ay, az = g["ax"], g["ay"], g["az"]
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    t = tongue_field(p, g)
    img = np.full(t.shape, 0.86)  # other soft tissue (muscles of the face and neck)
    head = _ellipsoid(p, (0.0, -5.0, 5.0), (68.0, 88.0, 78.0))
    img[(head > -7.0) & (head < 0)] = 1.45  # subcutaneous fat
    img[head >= 0] = 0.0  # outside the head
    # mandible: a U-shaped bar of bone around the front and sides, below the tongue
    r_arch = ax + 12.0
    yc = ay * 0.35
    rho = np.hypot(x, np.maximum(y - yc, 0.0) * 0.8)  # sides parallel behind yc, an arch in front
    arch = np.abs(rho - r_arch)
    bar = np.hypot(arch, np.maximum(np.abs(z + 0.9 * az) - 9.0, 0.0))
    back = y > -0.2 * ay
    img[(bar < 6.0) & back] = 0.55  # marrow
    img[(bar < 6.0) & (bar > 4.0) & back] = 0.08  # cortex
    # hard palate above the tongue, separated by an air gap; the oral air between
    palate_z = az + g["air_gap_mm"] + 2.0 * (1 - (y / ay) ** 2).clip(0, 1)
    plate = (z > palate_z) & (z < palate_z + 6.0) & (np.abs(x) < ax + 6.0) & (y > -0.25 * ay)
    air = (t > 0) & (z > 0.2 * az) & (z < palate_z) & (np.abs(x) < ax * 0.95) & (y > -0.3 * ay) & (y < ay + 4)
    img[air] = 0.03
    img[plate] = 0.12
    # soft palate resting on the back of the dorsum
    velum = _ellipsoid(p, (0.0, -0.55 * ay, az * 0.85 + g["velum_gap_mm"] + 4.0), (11.0, 13.0, 4.5))
    img[velum < 0] = g["velum_ratio"]
    # pharyngeal air behind the root
    ph = np.hypot(x / 1.4, y + ay * 1.05 + 4.0)
    img[(ph < g["pharynx_radius"]) & (z > -2.2 * az) & (z < 1.6 * az)] = 0.02
    # floor-of-mouth muscles under the tongue, a fat plane between that comes and goes
    plane = g["fat_plane_mm"] * np.clip(0.5 + 0.8 * np.cos(x / 9.0 + 0.4) * np.cos(y / 11.0), 0.0, 1.0)
    fom = (t > plane) & (t < plane + g["fom_thickness"]) & (z < -0.55 * az) & (rho < r_arch - 4.0)
    img[fom] = g["fom_ratio"]
    img[(t > 0) & (t <= plane) & (z < -0.55 * az) & (rho < r_arch - 4.0)] = 1.4  # the fat plane
    # sublingual glands beside the underside, in front
    for side in (-1.0, 1.0):
        gl = _ellipsoid(p, (side * 0.45 * ax, 0.45 * ay, -0.8 * az), (6.5, 12.0, 5.0))
        img[(gl < 0) & (t > 0)] = g["gland_ratio"]
    # the tongue, with a fine muscle texture
    inside = t < 0
    tex = ndimage.gaussian_filter(rng.normal(size=t.shape), 1.5 / spacing)
    tex /= max(float(tex.std()), 1e-9)
    img[inside] = 1.0 + 0.035 * tex[inside]
    return img, t


def make_subject(seed: int, spacing: float = 1.0, fov_mm: tuple[float, float, float] = (150.0, 160.0, 140.0)) -> HeldoutSubject:
    """One held-out subject at ``spacing`` mm isotropic voxels over ``fov_mm`` (x, y, z)."""
    from skimage.measure import marching_cubes

    g = draw_parameters(seed)
    rng = np.random.default_rng(99_000 + seed)
    shape = tuple(int(round(f / spacing)) for f in fov_mm)
    rot = _rotation(g["rx"], g["ry"], g["rz"])
    shift = np.array([g["tx"], g["ty"], g["tz"]])
    origin = -0.5 * np.asarray(fov_mm) + shift * 0.25 + np.array([0.0, -10.0, -10.0])
    affine = np.eye(4)
    affine[:3, :3] = np.eye(3) * spacing
    affine[:3, 3] = origin
    ii = np.stack(np.meshgrid(*[np.arange(s, dtype=np.float64) for s in shape], indexing="ij"), axis=-1)
    world = ii * spacing + origin
    head = (world - shift) @ rot  # world = rot @ head + shift
    img, t = _paint(head, g, rng, spacing)
    img = ndimage.gaussian_filter(img, g["psf_mm"] / spacing)
    # a smooth multiplicative bias field and Rician noise
    lo = ndimage.gaussian_filter(rng.normal(size=shape), 25.0 / spacing)
    lo /= max(float(np.abs(lo).max()), 1e-9)
    img = img * np.exp(g["bias"] * lo)
    sigma = g["noise"]
    img = np.hypot(img + rng.normal(scale=sigma, size=shape), rng.normal(scale=sigma, size=shape))
    label = (t < 0).astype(np.uint8)
    v, f, _, _ = marching_cubes(np.pad(t, 1, constant_values=10.0), 0.0)
    v = (v - 1.0) * spacing + origin
    return HeldoutSubject((BASE_INTENSITY * img).astype(np.float32), label, affine, v, f[:, ::-1].copy(),
                          {k: float(val) for k, val in g.items()})


def write_subject(subject: HeldoutSubject, folder: Path) -> dict[str, str]:
    """Writes image.nii.gz, labels.nii.gz and surface.ply into ``folder``; returns their paths."""
    from workbench.imaging.io import write_surface, write_volume
    from workbench.imaging.volume import Volume

    folder.mkdir(parents=True, exist_ok=True)
    paths = {"image": str(folder / "image.nii.gz"), "labels": str(folder / "labels.nii.gz"),
             "surface": str(folder / "surface.ply")}
    write_volume(Volume(subject.image, subject.affine), paths["image"])
    write_volume(Volume(subject.label, subject.affine), paths["labels"])
    write_surface(subject.vertices, subject.faces, paths["surface"])
    return paths
