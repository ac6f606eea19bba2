"""The procedural generic oropharynx: tissues as implicit shapes in the head's anatomical frame.

The anatomical frame is RAS+ mm with its origin near the centre of the tongue body (+x right, +y anterior,
+z superior). The head pose (a rigid transform) maps it to the world frame; the mandible, lower teeth and
the floor of the mouth rotate with the jaw about the temporomandibular axis.

Each :class:`Tissue` gives a signed distance (mm, negative inside) at points in the anatomical frame and a
bounding sphere. Tissues are painted in list order, later ones over earlier ones, so the list order is the
occlusion order: the tongue is painted last and its label is exactly its own interior. The tongue's base
overlaps the floor-of-mouth muscles and the sublingual glands lie against its sides: there is no gap of
another intensity between them, the tongue "fuses" into its neighbours as in real T2-weighted images.

Tissue classes (the codes of the tissue map; 1 = tongue as in every label map of the workbench):
see :data:`TISSUE_CODES`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from workbench.imaging.phantom import sdf
from workbench.imaging.phantom.params import SubjectParameters

Array = np.ndarray
SdfFn = Callable[[Array, Array, Array], Array]

TISSUE_CODES = {
    "air": 0,
    "tongue": 1,
    "floor_of_mouth": 2,
    "sublingual_gland": 3,
    "submandibular_gland": 4,
    "parotid_gland": 5,
    "muscle": 6,
    "fat": 7,
    "cortical_bone": 8,
    "marrow": 9,
    "teeth": 10,
    "airway": 11,
    "epiglottis": 12,
    "soft_palate": 13,
    "maxilla": 14,
    "vertebra": 15,
    "disc": 16,
}

#: Tissue whose intensity key differs from its class name.
_INTENSITY_OF = {"airway": "air"}

_GENIO_ROT = sdf.rotation_x(-0.6435)  # long axis along (0, 0.8, -0.6): anterior-inferior

#: Temporomandibular joint axis: a line parallel to x through this point (anatomical frame, mm).
TMJ = (0.0, -38.0, 26.0)


@dataclass(frozen=True)
class Tissue:
    """One painted structure.

    name: tissue class (a key of :data:`TISSUE_CODES`); centre (3,) mm and radius mm: a sphere in the
    anatomical frame containing the shape; sdf: (x, y, z) anatomical mm -> signed distance mm;
    modulation: optional (x, y, z, d) -> multiplicative intensity factor inside the shape.
    """

    name: str
    centre: tuple[float, float, float]
    radius: float
    sdf: SdfFn
    modulation: Callable[[Array, Array, Array, Array], Array] | None = None

    @property
    def code(self) -> int:
        return TISSUE_CODES[self.name]

    @property
    def intensity_key(self) -> str:
        return _INTENSITY_OF.get(self.name, self.name)


def _jaw_coords(x: Array, y: Array, z: Array, angle_deg: float) -> tuple[Array, Array, Array]:
    """Anatomical coordinates -> the mandible's own frame, for a jaw opened by ``angle_deg``."""
    if angle_deg == 0.0:
        return x, y, z
    # Opening lowers the chin: the mandible turns by -angle about +x through the TMJ axis, so its own
    # coordinates are the anatomical ones turned back by +angle.
    r = sdf.rotation_x(-np.deg2rad(angle_deg))
    u, v, w = sdf.rotated(x, y, z, TMJ, r)
    return u, v + TMJ[1], w + TMJ[2]


class Oropharynx:
    """The shapes of one subject (built from its :class:`SubjectParameters`)."""

    def __init__(self, params: SubjectParameters) -> None:
        self.params = params
        s = params.surroundings
        t = params.tongue
        self.jaw_deg = float(s.jaw_opening_deg)
        self.m = float(s.mandible_scale)
        self.z_ridge = 8.0
        self.palate_h = float(s.palate_height_mm)
        self.floor_t = float(s.floor_thickness_mm)
        self.gland = float(s.gland_scale)
        self.fat_t = float(s.fat_thickness_mm)
        self.airway_w = float(s.airway_width)
        self.hyoid_dy, self.hyoid_dz = (float(v) for v in s.hyoid_offset_mm)
        self.t_scale = np.asarray(t.scale, dtype=np.float64)
        self.t_amp = np.asarray(t.warp_amplitude, dtype=np.float64)
        self.t_k = np.asarray(t.warp_wavevector, dtype=np.float64)
        self.t_phase = np.asarray(t.warp_phase, dtype=np.float64)
        self.t_offset = np.asarray(t.offset, dtype=np.float64)
        self.t_dorsum = float(t.dorsum)
        self.t_root = float(t.root_shift)

    # --- bones -----------------------------------------------------------------------------------------
    def mandible(self, x: Array, y: Array, z: Array, inset: float = 0.0) -> Array:
        """The mandible (body along the dental arch plus both rami); ``inset`` mm shrinks it (marrow)."""
        u, v, w = _jaw_coords(x, y, z, self.jaw_deg)
        m = self.m
        d_arch = sdf.arch_distance(u, v, 20.0, 25.0 * m, (46.0 * m, 20.0 - 52.0 * m))
        body = sdf.tube_section(d_arch, w + 27.0, 6.0 - inset, 15.0 - inset)
        ramus = sdf.oriented_ellipsoid(np.abs(u), v, w, (46.5 * m, -36.0, -2.0),
                                       (5.0 - inset, 13.0 - inset, 31.0 - inset), sdf.rotation_x(0.18))
        return sdf.smooth_union(body, ramus, 5.0)

    def lower_teeth(self, x: Array, y: Array, z: Array) -> Array:
        u, v, w = _jaw_coords(x, y, z, self.jaw_deg)
        m = self.m
        d_arch = sdf.arch_distance(u, v, 20.0, 24.5 * m, (40.0 * m, 20.0 - 34.0 * m))
        return sdf.tube_section(d_arch, w + 8.0, 4.5, 5.5)

    def upper_teeth(self, x: Array, y: Array, z: Array) -> Array:
        d_arch = sdf.arch_distance(x, y, 20.0, 25.5, (41.0, -14.0))
        return sdf.tube_section(d_arch, z - 3.0, 4.5, 5.5)

    def hyoid(self, x: Array, y: Array, z: Array, inset: float = 0.0) -> Array:
        yc = -22.0 + self.hyoid_dy
        zc = -49.0 + self.hyoid_dz
        d_arch = sdf.arch_distance(x, y, yc, 13.0, (21.0, yc - 20.0))
        return sdf.tube_section(d_arch, z - zc, 3.2 - inset, 4.8 - inset)

    def maxilla(self, x: Array, y: Array, z: Array) -> Array:
        """Maxillary bone above the alveolar ridge, hollowed by the oral vault (the palate's under side)."""
        zr = self.z_ridge
        block = sdf.intersection(sdf.ellipsoid(x, y, z, (0.0, 8.0, zr + 22.0), (46.0, 44.0, 28.0)),
                                 sdf.half_space(z, zr - 1.5, inside_below=False))
        return sdf.subtraction(block, self.oral_vault(x, y, z))

    def oral_vault(self, x: Array, y: Array, z: Array) -> Array:
        """The air space under the hard palate (apex at the ridge level + palate height)."""
        return sdf.ellipsoid(x, y, z, (0.0, 12.0, self.z_ridge - 3.0), (20.0, 30.0, self.palate_h + 3.0))

    def nasal_cavity(self, x: Array, y: Array, z: Array) -> Array:
        floor = self.z_ridge + self.palate_h + 5.0
        nasal = sdf.ellipsoid(x, y, z, (0.0, 4.0, floor + 15.0), (13.0, 42.0, 15.0))
        sinus = sdf.ellipsoid(np.abs(x), y, z, (27.0, 12.0, floor + 17.0), (11.0, 16.0, 13.0))
        return np.minimum(nasal, sinus)

    # --- soft tissue -----------------------------------------------------------------------------------
    def tongue_raw(self, x: Array, y: Array, z: Array) -> Array:
        """The tongue before it yields to bone: generic shape, smooth random warp, scale, offset."""
        px = x - self.t_offset[0]
        py = y - self.t_offset[1]
        pz = z - self.t_offset[2]
        # smooth random displacement u(p) = sum_k a_k sin(k . p + phase_k)
        qx, qy, qz = px, py, pz
        for a, k, ph in zip(self.t_amp, self.t_k, self.t_phase):
            s = np.sin(k[0] * px + k[1] * py + k[2] * pz + ph)
            qx = qx - a[0] * s
            qy = qy - a[1] * s
            qz = qz - a[2] * s
        sx, sy, sz = self.t_scale
        qx = qx / sx
        qy = qy / sy
        qz = qz / sz
        # the blade thins towards the tip: heights shrink by up to 40 % over the anterior half
        taper = 1.0 - 0.4 * np.clip((qy - 5.0) / 34.0, 0.0, 1.0)
        body = sdf.ellipsoid(qx, qy, (qz + 4.0 * (1.0 - taper)) / taper, (0.0, 5.0, 0.0),
                             (23.0, 34.0, 17.0 * self.t_dorsum)) * taper
        root = sdf.ellipsoid(qx, qy, qz, (0.0, -13.0, -17.0 + self.t_root), (21.0, 17.0, 21.0))
        # genioglossus fan: from the genial tubercle (anterior, low) up and back into the body
        genio = sdf.oriented_ellipsoid(qx, qy, qz, (0.0, 13.0, -16.0), (12.5, 26.0, 10.0), _GENIO_ROT)
        d = sdf.smooth_union(sdf.smooth_union(body, root, 8.0), genio, 7.0)
        return d * float(np.min(self.t_scale))

    def tongue(self, x: Array, y: Array, z: Array) -> Array:
        """The tongue: where the warped shape would enter bone or teeth, it yields (it rests against them)."""
        d = self.tongue_raw(x, y, z)
        # bone only matters near or inside the tongue: farther out the distance stays positive anyway
        near = d < 3.0
        if not near.any():
            return d
        xb, yb, zb = (np.broadcast_to(c, d.shape)[near] for c in (x, y, z))
        bone = np.minimum(self.maxilla(xb, yb, zb), self.mandible(xb, yb, zb))
        bone = np.minimum(bone, np.minimum(self.upper_teeth(xb, yb, zb), self.lower_teeth(xb, yb, zb)))
        bone = np.minimum(bone, self.hyoid(xb, yb, zb))
        out = np.array(d, copy=True)
        out[near] = sdf.subtraction(d[near], bone - 0.8)
        return out

    def tongue_modulation(self, x: Array, y: Array, z: Array, d: Array) -> Array:
        """Brighter midline lingual septum (fibro-fatty) inside the tongue, away from its surface."""
        depth = np.clip(-d / 4.0, 0.0, 1.0)
        return 1.0 + 0.35 * depth * np.exp(-((x - self.t_offset[0]) / 1.1) ** 2)

    def floor_of_mouth(self, x: Array, y: Array, z: Array) -> Array:
        """Mylohyoid / geniohyoid / anterior digastric sling under the tongue, moving with the jaw (half)."""
        u, v, w = _jaw_coords(x, y, z, 0.5 * self.jaw_deg)
        top = -17.0
        bottom = -41.0 - self.floor_t
        return sdf.ellipsoid(u, v, w, (0.0, 9.0, 0.5 * (top + bottom)), (31.0 * self.m, 34.0, 0.5 * (top - bottom)))

    def body(self, x: Array, y: Array, z: Array, inset: float = 0.0) -> Array:
        """Skin surface of the lower face and neck (``inset`` mm below it for the fat layer)."""
        face = sdf.ellipsoid(x, y, z, (0.0, -6.0, 8.0), (64.0 - inset, 72.0 - inset, 95.0 - inset))
        chin = sdf.ellipsoid(x, y, z, (0.0, 44.0, -14.0), (36.0 - inset, 24.0 - inset, 38.0 - inset))
        neck = sdf.ellipsoid(x, y, z, (0.0, -22.0, -80.0), (56.0 - inset, 56.0 - inset, 70.0 - inset))
        return sdf.smooth_union(sdf.smooth_union(face, chin, 12.0), neck, 15.0)

    def airway(self, x: Array, y: Array, z: Array) -> Array:
        w = self.airway_w
        pharynx = sdf.ellipsoid(x, y, z, (0.0, -41.0, -14.0), (13.0 * w, 7.5 * w, 52.0))
        vallecula = sdf.ellipsoid(x, y, z, (0.0, -32.5, -37.0 + self.hyoid_dz), (9.0, 3.5, 4.0))
        return np.minimum(pharynx, vallecula)

    def epiglottis(self, x: Array, y: Array, z: Array) -> Array:
        return sdf.oriented_ellipsoid(x, y, z, (0.0, -37.0, -31.0 + self.hyoid_dz), (10.0, 1.8, 14.0),
                                      sdf.rotation_x(0.3))

    def soft_palate(self, x: Array, y: Array, z: Array) -> Array:
        zr = self.z_ridge + 0.6 * self.palate_h
        return sdf.oriented_ellipsoid(x, y, z, (0.0, -21.0, zr - 9.0), (15.0, 5.0, 17.0), sdf.rotation_x(-0.85))

    def sublingual(self, x: Array, y: Array, z: Array) -> Array:
        u, v, w = _jaw_coords(x, y, z, 0.5 * self.jaw_deg)
        g = self.gland
        return sdf.oriented_ellipsoid(np.abs(u), v, w, (18.5 * self.m, 20.0, -21.0), (5.0 * g, 13.0 * g, 5.5 * g),
                                      sdf.rotation_z(0.45))

    def submandibular(self, x: Array, y: Array, z: Array) -> Array:
        u, v, w = _jaw_coords(x, y, z, 0.5 * self.jaw_deg)
        g = self.gland
        return sdf.ellipsoid(np.abs(u), v, w, (33.0 * self.m, -10.0, -44.0), (9.0 * g, 15.0 * g, 10.0 * g))

    def parotid(self, x: Array, y: Array, z: Array) -> Array:
        return sdf.ellipsoid(np.abs(x), y, z, (54.0, -42.0, 6.0), (8.0, 14.0, 24.0))

    def fat_pads(self, x: Array, y: Array, z: Array) -> Array:
        para = sdf.ellipsoid(np.abs(x), y, z, (25.0, -38.0, -4.0), (6.5, 9.0, 22.0))
        buccal = sdf.ellipsoid(np.abs(x), y, z, (45.0, 12.0, 2.0), (8.0, 16.0, 12.0))
        submental = sdf.ellipsoid(x, y, z, (0.0, 22.0, -57.0 - self.floor_t), (27.0, 22.0, 7.0))
        return np.minimum(np.minimum(para, buccal), submental)

    def vertebrae(self, x: Array, y: Array, z: Array, which: str) -> Array:
        levels = (-58.0, -36.0, -14.0, 8.0)
        if which == "disc":
            return np.min([sdf.ellipsoid(x, y, z, (0.0, -64.0, lv + 11.0), (15.0, 10.0, 2.5)) for lv in levels[:-1]],
                          axis=0)
        return np.min([sdf.ellipsoid(x, y, z, (0.0, -64.0, lv), (16.0, 11.0, 9.0)) for lv in levels], axis=0)

    # --- the painting order --------------------------------------------------------------------------
    def tissues(self) -> list[Tissue]:
        """All tissues in painting order (later ones cover earlier ones); the tongue comes last."""
        zr = self.z_ridge
        return [
            Tissue("fat", (0.0, -10.0, -20.0), 125.0, self.body),
            Tissue("muscle", (0.0, -10.0, -20.0), 125.0, lambda x, y, z: self.body(x, y, z, self.fat_t)),
            Tissue("fat", (0.0, -10.0, -20.0), 95.0, self.fat_pads),
            Tissue("parotid_gland", (0.0, -42.0, 6.0), 54.0 + 26.0, self.parotid),
            Tissue("vertebra", (0.0, -64.0, -25.0), 50.0, lambda x, y, z: self.vertebrae(x, y, z, "body")),
            Tissue("disc", (0.0, -64.0, -25.0), 45.0, lambda x, y, z: self.vertebrae(x, y, z, "disc")),
            Tissue("floor_of_mouth", (0.0, 9.0, -35.0), 75.0, self.floor_of_mouth),
            Tissue("submandibular_gland", (0.0, -10.0, -44.0), 65.0, self.submandibular),
            Tissue("sublingual_gland", (0.0, 20.0, -21.0), 45.0, self.sublingual),
            Tissue("maxilla", (0.0, 8.0, zr + 22.0), 70.0, self.maxilla),
            Tissue("airway", (0.0, 4.0, zr + 35.0), 65.0, self.nasal_cavity),
            Tissue("airway", (0.0, 10.0, zr - 3.0), 50.0, self.oral_vault),
            Tissue("airway", (0.0, -30.0, -20.0), 70.0, self.airway),
            Tissue("soft_palate", (0.0, -21.0, zr), 30.0, self.soft_palate),
            Tissue("epiglottis", (0.0, -37.0, -31.0), 25.0, self.epiglottis),
            Tissue("cortical_bone", (0.0, -8.0, -14.0), 95.0, self.mandible),
            Tissue("marrow", (0.0, -8.0, -14.0), 95.0, lambda x, y, z: self.mandible(x, y, z, 2.2)),
            Tissue("cortical_bone", (0.0, -30.0, -49.0), 40.0, self.hyoid),
            Tissue("marrow", (0.0, -30.0, -49.0), 40.0, lambda x, y, z: self.hyoid(x, y, z, 1.4)),
            Tissue("teeth", (0.0, 5.0, -8.0), 75.0, self.lower_teeth),
            Tissue("teeth", (0.0, 5.0, 3.0), 60.0, self.upper_teeth),
            Tissue("tongue", self.tongue_centre(), self.tongue_radius(), self.tongue, self.tongue_modulation),
        ]

    def tongue_centre(self) -> tuple[float, float, float]:
        """Centre (mm, anatomical frame) of the sphere of :meth:`tongue_radius`."""
        c = self.t_offset + np.array([0.0, 0.0, -10.0])
        return float(c[0]), float(c[1]), float(c[2])

    def tongue_radius(self) -> float:
        """Radius (mm) of a sphere about (offset + (0, 0, -10)) that holds the tongue."""
        warp = float(np.abs(self.t_amp).sum(axis=0).max())
        return 52.0 * float(np.max(self.t_scale)) + warp + 3.0
