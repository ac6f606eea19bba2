"""Ground-truth label maps of the phantom's other structures: the mandible, the hyoid and the airway.

Each label is read off the painted tissue map, so it is what the image shows (no voxel another tissue
covers), and split between the structures by their own implicit shapes:

* mandible, hyoid: the bone voxels (cortical bone or marrow, codes 8 and 9, which only these two bones
  carry) nearer (by signed distance) to the mandible than to the hyoid, and the others;
* airway: the pharyngeal airway, the airway voxels (code 11) inside the pharynx-and-vallecula shape of
  :meth:`~workbench.imaging.phantom.anatomy.Oropharynx.airway`: the nasal cavity, the sinuses and the air
  under the hard palate (which the tongue separates from the pharynx in this phantom) are left out.

Nothing here changes the image or the tongue label: the labels are computed from the tissue map after
painting. Labels are uint8 (I, J, K) on the image grid, 1 = the structure.
"""

from __future__ import annotations

import numpy as np

from workbench.imaging.phantom.anatomy import TISSUE_CODES, Oropharynx

#: the structures labelled besides the tongue, in the order their files are written
STRUCTURES = ("mandible", "hyoid", "airway")
#: what each label holds (recorded in the label volume's metadata)
DEFINITIONS = {
    "mandible": "mandible (cortical bone and marrow), teeth excluded",
    "hyoid": "hyoid bone (cortical bone and marrow)",
    "airway": "pharyngeal airway: oropharynx, hypopharynx and valleculae; nasal cavity and oral air excluded",
}


def _anatomical(idx: np.ndarray, origin: np.ndarray, spacing: float, rotation: np.ndarray,
                translation: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Anatomical coordinates (three float32 (n,) arrays, mm) of voxel indices ``idx`` (n, 3)."""
    world = origin[None, :] + spacing * idx.astype(np.float64) - translation[None, :]
    anat = world @ rotation  # anat = R^T (w - t), row-wise
    return (anat[:, 0].astype(np.float32), anat[:, 1].astype(np.float32), anat[:, 2].astype(np.float32))


def structure_labels(oro: Oropharynx, tissue_map: np.ndarray, origin: np.ndarray, spacing: float,
                     rotation: np.ndarray, translation: np.ndarray) -> dict[str, np.ndarray]:
    """The label maps of :data:`STRUCTURES` on the painted grid.

    oro: the subject's shapes; tissue_map: (I, J, K) uint8 painted tissue codes; origin (3,) world mm of
    voxel (0, 0, 0); spacing: isotropic voxel size (mm); rotation (3, 3), translation (3,) mm: the head
    pose (world = rotation @ anat + translation). Returns {name: (I, J, K) uint8, 1 = inside}.
    """
    origin = np.asarray(origin, dtype=np.float64)
    rotation = np.asarray(rotation, dtype=np.float64)
    translation = np.asarray(translation, dtype=np.float64)
    out = {name: np.zeros(tissue_map.shape, dtype=np.uint8) for name in STRUCTURES}
    bone = np.isin(tissue_map, (TISSUE_CODES["cortical_bone"], TISSUE_CODES["marrow"]))
    idx = np.argwhere(bone)
    if len(idx):
        x, y, z = _anatomical(idx, origin, spacing, rotation, translation)
        to_mandible = np.asarray(oro.mandible(x, y, z)) <= np.asarray(oro.hyoid(x, y, z))
        for name, sel in (("mandible", to_mandible), ("hyoid", ~to_mandible)):
            i = idx[sel]
            out[name][i[:, 0], i[:, 1], i[:, 2]] = 1
    idx = np.argwhere(tissue_map == TISSUE_CODES["airway"])
    if len(idx):
        x, y, z = _anatomical(idx, origin, spacing, rotation, translation)
        i = idx[np.asarray(oro.airway(x, y, z)) <= 0.0]
        out["airway"][i[:, 0], i[:, 1], i[:, 2]] = 1
    return out
