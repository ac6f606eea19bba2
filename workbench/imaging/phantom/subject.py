"""One synthetic subject: parameters -> anatomy -> acquisition -> isotropic image, labels and surface."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from workbench.imaging.phantom import render
from workbench.imaging.phantom.anatomy import TISSUE_CODES, Oropharynx
from workbench.imaging.phantom.params import SubjectParameters, sample_parameters
from workbench.imaging.phantom.sdf import rotation_x, rotation_y, rotation_z
from workbench.imaging.phantom.structures import DEFINITIONS, STRUCTURES, structure_labels
from workbench.imaging.phantom.surface import surface_from_sdf
from workbench.imaging.volume import Volume

log = logging.getLogger(__name__)

#: Version of the generator: bumped whenever the same (group, seed) would give a different subject.
GENERATOR_VERSION = 1

#: In-plane resolution, slice thickness and slice spacing of the simulated stacks (mm).
IN_PLANE_MM = 0.94
SLICE_THICKNESS_MM = 3.0
SLICE_SPACING_MM = 3.0
#: Default field of view (mm) of the isotropic reconstruction: 160 x 160 x 138 voxels of 0.94 mm.
DEFAULT_FOV_MM = (150.4, 150.4, 129.7)
STACK_NAMES = ("sagittal", "coronal", "axial")  # slice normal along grid axis 0, 1, 2


@dataclass
class PhantomSubject:
    """A generated subject.

    image: isotropic reconstruction (float32, scanner units); labels: uint8, 1 = tongue; tissues: uint8
    tissue classes (:data:`~workbench.imaging.phantom.anatomy.TISSUE_CODES`); tongue_vertices (n, 3)
    float64 world mm and tongue_faces (m, 3) int64: watertight ground-truth surface with outward normals;
    stacks: the three simulated acquisitions (sagittal, coronal, axial; a single-stack subject of the hard
    cohort: its one stack, which is also ``image``) as volumes with 3 mm spacing along their slice axis; description: JSON-serialisable parameters and facts.
    structures: the label maps of the mandible, the hyoid and the airway
    (:data:`~workbench.imaging.phantom.structures.STRUCTURES`), uint8 Volumes on the labels' grid, 1 = the
    structure (:mod:`workbench.imaging.phantom.structures`).
    """

    subject_id: str
    group: str
    seed: int
    image: Volume
    labels: Volume
    tissues: Volume
    tongue_vertices: np.ndarray
    tongue_faces: np.ndarray
    stacks: list[Volume]
    params: SubjectParameters
    description: dict[str, Any] = field(default_factory=dict)
    structures: dict[str, Volume] = field(default_factory=dict)


def pose_of(params: SubjectParameters) -> render.Pose:
    """Head pose: rotation Rz(yaw) Ry(roll) Rx(pitch), then translation (mm); the hard cohort's
    :class:`~workbench.imaging.phantom.params.Variation` replaces the surroundings' small pose."""
    s = params.variation if params.variation is not None else params.surroundings
    pitch, roll, yaw = np.deg2rad(np.asarray(s.pose_rotation_deg, dtype=np.float64))
    rot = rotation_z(yaw) @ rotation_y(roll) @ rotation_x(pitch)
    return render.Pose(rot, np.asarray(s.pose_translation_mm, dtype=np.float64))


def _stack_affine(grid: render.Grid, stack: render.Stack) -> np.ndarray:
    a = grid.affine.copy()
    step = stack.centres[1] - stack.centres[0] if len(stack.centres) > 1 else 1.0
    a[:3, 3] = a[:3, 3] + a[:3, stack.axis] * stack.centres[0]
    a[:3, stack.axis] = a[:3, stack.axis] * step
    return a


def generate_subject(subject_id: str, group: str, seed: int, *, spacing: float = IN_PLANE_MM,
                     fov_mm: tuple[float, float, float] = DEFAULT_FOV_MM, recon_iterations: int = 2,
                     surface_factor: int = 2, hard: bool = False) -> PhantomSubject:
    """Generates one subject.

    Parameters
    ----------
    subject_id: name written into the description ("M01").
    group: "male" | "female" (the tongue's size distribution).
    seed: non-negative int; the same (group, seed) gives the same subject, bit for bit.
    spacing: voxel size of the isotropic grid and in-plane resolution of the stacks (mm); the slices are
        always 3 mm thick and 3 mm apart. Tests use a coarser grid.
    fov_mm: (3,) field of view (mm) along x, y, z.
    recon_iterations: back-projection iterations of the reconstruction.
    surface_factor: the ground-truth surface is extracted on a grid this many times finer than the image.
    hard: a subject of the hard cohort (:class:`~workbench.imaging.phantom.params.Variation`): its own head
        pose (+-25 mm, +-15 degrees) and field of view (``fov_mm`` times the variation's factors), for some
        subjects a T1-like contrast, and for some the image is one anisotropic stack (in-plane ``spacing``,
        3 mm slices; the labels then are the stack's voxels at least half inside the tongue, the tissue
        map the nearest grid slice's). Same tongue and surroundings as the ordinary subject of this seed.
    """
    params = sample_parameters(subject_id, group, seed, hard=hard)
    var = params.variation
    if var is not None:
        fov_mm = (float(fov_mm[0] * var.fov_factor[0]), float(fov_mm[1] * var.fov_factor[1]),
                  float(fov_mm[2] * var.fov_factor[2]))
    grid = render.Grid.from_fov(fov_mm, spacing)
    pose = pose_of(params)
    oro = Oropharynx(params)
    acq = params.acquisition

    painted = render.paint(oro.tissues(), acq.intensity, grid, pose)
    obj = painted.obj
    obj *= 1.0 + np.float32(acq.texture_amplitude) * render.texture_field(grid.shape, spacing, acq.texture_seed)
    obj *= render.bias_field(grid, acq.bias_strength, np.asarray(acq.bias_coefficients))
    obj *= np.float32(acq.gain)

    rng = np.random.default_rng(acq.noise_seed)
    sigma = acq.noise_sigma * acq.gain
    single = None if var is None or var.stack is None else STACK_NAMES.index(var.stack)
    axes_acquired = range(3) if single is None else [single]
    stacks = [render.acquire_stack(obj, axis, spacing, SLICE_THICKNESS_MM, SLICE_SPACING_MM, sigma, rng)
              for axis in axes_acquired]
    del obj
    labels = np.zeros(grid.shape, dtype=np.uint8)
    labels[painted.tongue_box] = painted.tongue_sdf < 0
    verts, faces = _tongue_surface(oro, pose, grid, painted, surface_factor)
    tissue_map = painted.tissues
    others = structure_labels(oro, tissue_map, grid.origin, grid.spacing, pose.rotation, pose.translation)
    affine = grid.affine
    if single is None:
        image = render.reconstruct(stacks, grid.shape, recon_iterations)
    else:
        st = stacks[0]
        image = st.data
        affine = _stack_affine(grid, st)
        labels = (render.slab_average(labels, single, st.centres, st.thickness_vox) >= 0.5).astype(np.uint8)
        nearest = np.clip(np.round(st.centres).astype(np.intp), 0, grid.shape[single] - 1)
        tissue_map = np.ascontiguousarray(np.take(tissue_map, nearest, axis=single))
        others = {k: (render.slab_average(v, single, st.centres, st.thickness_vox) >= 0.5).astype(np.uint8)
                  for k, v in others.items()}
    # quantised to 1/16 of a scanner unit (far below the noise): the files compress twice as well
    image = (np.round(image * 16.0) / 16.0).astype(np.float32)

    weighting = "T2" if var is None else var.contrast
    meta = {"modality": "MR", "source_format": "phantom", "subject": subject_id}
    desc = _description(params, grid, verts, faces, labels, sigma, recon_iterations)
    if var is not None:
        desc["variation"] = params.as_dict()["variation"]
        desc["image_grid"] = {"shape": list(image.shape),
                              "spacing_mm": [float(v) for v in np.linalg.norm(affine[:3, :3], axis=0)]}
        if single is not None:
            desc["acquisition"]["stacks"] = [STACK_NAMES[single]]
            desc["acquisition"]["reconstruction"] = "none: the image is the single stack"
    return PhantomSubject(
        subject_id=subject_id, group=group, seed=int(seed),
        image=Volume(image, affine, {**meta, "kind": "image", "weighting": weighting}),
        labels=Volume(labels, affine.copy(), {**meta, "kind": "labels", "labels": {"1": "tongue"}}),
        tissues=Volume(tissue_map, affine.copy(), {**meta, "kind": "labels",
                                                   "labels": {str(v): k for k, v in TISSUE_CODES.items()}}),
        tongue_vertices=verts, tongue_faces=faces,
        stacks=[Volume(s.data, _stack_affine(grid, s), {**meta, "kind": "stack", "orientation": name,
                                                         "slice_thickness_mm": SLICE_THICKNESS_MM})
                for s, name in zip(stacks, [STACK_NAMES[a] for a in axes_acquired])],
        params=params, description=desc,
        structures={k: Volume(others[k], affine.copy(), {**meta, "kind": "labels", "labels": {"1": k},
                                                        "definition": DEFINITIONS[k]}) for k in STRUCTURES},
    )


def _tongue_surface(oro: Oropharynx, pose: render.Pose, grid: render.Grid, painted: render.Painted,
                    factor: int) -> tuple[np.ndarray, np.ndarray]:
    """Marching cubes of the tongue's implicit function on a grid ``factor`` times finer than the image's."""
    near = painted.tongue_sdf < grid.spacing
    idx = np.argwhere(near)
    lo = idx.min(axis=0) + [s.start for s in painted.tongue_box] - 2
    hi = idx.max(axis=0) + [s.start for s in painted.tongue_box] + 2
    h = grid.spacing / max(1, int(factor))
    axes = [grid.origin[d] + grid.spacing * lo[d] + h * np.arange(int(round((hi[d] - lo[d]) * grid.spacing / h)) + 1)
            for d in range(3)]
    d = render.banded_sdf(oro.tongue, pose, *axes)
    return surface_from_sdf(d, np.array([a[0] for a in axes]), h)


def _description(params: SubjectParameters, grid: render.Grid, verts: np.ndarray, faces: np.ndarray,
                 labels: np.ndarray, sigma: float, iterations: int) -> dict[str, Any]:
    import trimesh

    mesh = trimesh.Trimesh(verts, faces, process=False)
    p = params.as_dict()
    return {
        "format": "workbench.phantom_subject",
        "version": 1,
        "generator_version": GENERATOR_VERSION,
        "id": params.subject_id,
        "group": params.group,
        "seed": params.seed,
        "tongue": p["tongue"],
        "surroundings": p["surroundings"],
        "acquisition": {
            **p["acquisition"],
            "noise_sigma_scanner_units": float(sigma),
            "stacks": list(STACK_NAMES),
            "in_plane_mm": float(grid.spacing),
            "slice_thickness_mm": SLICE_THICKNESS_MM,
            "slice_spacing_mm": SLICE_SPACING_MM,
            "reconstruction": f"mean of the three stacks + {iterations} back-projection iterations",
        },
        "grid": {"shape": list(grid.shape), "spacing_mm": float(grid.spacing),
                 "centre_mm": list(grid.centre)},
        "ground_truth": {
            "tongue_volume_mm3": float(mesh.volume),
            "tongue_label_voxels": int(labels.sum()),
            "surface_vertices": int(len(verts)),
            "surface_faces": int(len(faces)),
            "labels": {"0": "background", "1": "tongue"},
            "definition": "tongue body, genioglossus and root down to the hyoid; excludes the floor-of-mouth "
                          "sling (mylohyoid, geniohyoid, anterior digastric), salivary glands, epiglottis, "
                          "hyoid and mandible",
        },
        "tissue_codes": dict(TISSUE_CODES),
    }
