"""A cine folder as written by ``workbench phantom cine`` (:mod:`workbench.imaging.phantom.cine_writer`),
and the source model that segments its frame 0.

The source of frame 0 (:func:`perturbed_source`) is a *different tongue in the same head*: the cine's
frame-0 truth tongue surface deformed by a known smooth map (a scaling about its centroid, a small
rotation, a shift and a low-frequency bump field), its own image rendered by the phantom's cine
acquisition from the frame-0 label map with the tongue replaced by the deformed one, and noise from a
generator of its own. What it shares with the truth: the surrounding anatomy (bones, airway, soft
tissue) and the imaging protocol; the tongue's shape is the truth's under that deformation.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from workbench.errors import InputError
from workbench.imaging.volume import Volume
from workbench.types import FloatArray, IntArray, StrPath

CINE_FORMAT = "workbench-cine-phantom"


@dataclass(frozen=True, eq=False)
class CineFolder:
    """A cine folder: ``root`` with ``cine.json`` (its index) and ``frames/NN/cine.nii.gz``; the truth
    files (``labels.nii.gz``, ``tongue.ply``, ``displacement.npz``) are read only by the evaluation."""

    root: Path
    index: dict[str, Any]

    @classmethod
    def open(cls, path: StrPath) -> CineFolder:
        root = Path(path)
        idx = root / "cine.json"
        if not idx.is_file():
            raise InputError(f"{root} is not a cine folder (no cine.json; make one with workbench phantom cine)",
                             "cine")
        try:
            index = json.loads(idx.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise InputError(f"cannot read {idx}: {exc}", "cine") from None
        if index.get("format") != CINE_FORMAT:
            raise InputError(f"{idx} is not a {CINE_FORMAT} index (format {index.get('format')!r})", "cine")
        n = int(index.get("n_frames", 0))
        missing = [f for f in range(n) if not (root / "frames" / f"{f:02d}" / "cine.nii.gz").is_file()]
        if n < 1 or missing:
            raise InputError(f"the cine folder lacks frames {missing[:5]} of {n}", "cine")
        return cls(root, index)

    @property
    def n_frames(self) -> int:
        return int(self.index["n_frames"])

    @property
    def times(self) -> FloatArray:
        """(F,) s, frame times."""
        return np.asarray(self.index["times_s"], dtype=np.float64)

    def frame_dir(self, frame: int) -> Path:
        if not 0 <= frame < self.n_frames:
            raise InputError(f"frame {frame} is not in 0..{self.n_frames - 1}", "frame")
        return self.root / "frames" / f"{frame:02d}"

    def stack(self, frame: int) -> Volume:
        """The frame's cine stack (sagittal, mm)."""
        from workbench.imaging.io import read_volume

        return read_volume(self.frame_dir(frame) / "cine.nii.gz")

    @property
    def tag_names(self) -> tuple[str, ...]:
        """The tagged acquisitions of the folder (e.g. ("x", "y", "z")), () when it has none."""
        tagged = self.index.get("tagged") or {}
        names = tuple(sorted(tagged.get("acquisitions", {})))
        if not names or not all((self.frame_dir(f) / f"tag_{n}.nii.gz").is_file()
                                for f in range(self.n_frames) for n in names):
            return ()
        return names

    def tagged(self, frame: int, name: str) -> Volume:
        """The frame's tagged stack ``name`` (tags normal to that axis; mm)."""
        from workbench.imaging.io import read_volume

        return read_volume(self.frame_dir(frame) / f"tag_{name}.nii.gz")

    @property
    def tag_spacing_mm(self) -> float:
        """The tag period (mm) written in the index."""
        return float((self.index.get("tagged") or {})["spacing_mm"])

    def labels(self, frame: int) -> Volume:
        """Truth label map (uint8, 1 = tongue) on the fine grid."""
        from workbench.imaging.io import read_volume

        return read_volume(self.frame_dir(frame) / "labels.nii.gz")

    def tongue(self, frame: int) -> tuple[FloatArray, IntArray]:
        """Truth tongue surface: vertices (n, 3) mm and faces (m, 3)."""
        from workbench.imaging.io import read_surface

        v, f = read_surface(self.frame_dir(frame) / "tongue.ply")
        return np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)

    def truth_fields(self) -> tuple[FloatArray, FloatArray, np.ndarray]:
        """Truth displacement fields (F, I, J, K, 3) mm, their grid affine (4, 4) and ``inside`` (I, J, K)."""
        p = self.root / "displacement.npz"
        if not p.is_file():
            raise InputError(f"{p} is missing: the truth field is needed for the evaluation", "cine")
        with np.load(p, allow_pickle=False) as z:
            return (np.asarray(z["fields"], dtype=np.float64), np.asarray(z["affine"], dtype=np.float64),
                    np.asarray(z["inside"], dtype=bool))


def smooth_perturbation(vertices: FloatArray, *, scale: float = 1.06, angle_deg: float = 4.0,
                        shift_mm: tuple[float, float, float] = (1.5, -2.0, 1.5), bump_mm: float = 2.0,
                        wavelength_mm: float = 60.0, seed: int = 0) -> FloatArray:
    """(n, 3) mm: ``vertices`` under x -> c + s R (x - c) + t + b(x), with R a rotation of ``angle_deg``
    about x (sagittal plane) and b a sum of three sinusoids of ``wavelength_mm`` of amplitude ``bump_mm``
    (random directions and phases from ``seed``)."""
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or not len(v):
        raise InputError("vertices must be a non-empty (n, 3) array", "vertices")
    if not (scale > 0 and wavelength_mm > 0):
        raise InputError("scale and wavelength must be positive", "perturbation")
    rng = np.random.default_rng(seed)
    c = v.mean(axis=0)
    a = np.deg2rad(angle_deg)
    rot = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]])
    out = c + scale * (v - c) @ rot.T + np.asarray(shift_mm, dtype=np.float64)
    k = rng.normal(size=(3, 3))
    k = 2 * np.pi / wavelength_mm * k / np.linalg.norm(k, axis=1, keepdims=True)
    amp = rng.normal(size=(3, 3))
    amp = bump_mm * amp / np.linalg.norm(amp, axis=1, keepdims=True)
    phase = rng.uniform(0, 2 * np.pi, 3)
    return np.asarray(out + np.sin((v - c) @ k.T + phase) @ amp)


def perturbed_source(cine: CineFolder, n_vertices: int = 2502, seed: int = 0) -> Any:
    """The frame-0 :class:`~workbench.segmentation.source.SourceModel`: the deformed truth tongue and
    its own rendered image (see the module docstring)."""
    from workbench.geometry import rasterize_surface
    from workbench.imaging.phantom.cine import TONGUE, acquire_frame
    from workbench.segmentation.remesh import remesh
    from workbench.segmentation.source import SourceModel

    v, f = cine.tongue(0)
    v, f = remesh(v, f, n_vertices, source="frame-0 truth tongue")
    pv = smooth_perturbation(v, seed=seed)
    lab = cine.labels(0)
    data = np.asarray(lab.data, dtype=np.uint8).copy()
    data[data == TONGUE] = 0
    data[rasterize_surface(pv, f, lab.affine, lab.shape)] = TONGUE
    image = acquire_frame(data, lab.affine, np.random.default_rng([int(seed), 9001]))
    origin = {"source_image": {"generator": "tracking.perturbed_source", "seed": int(seed)},
              "source_surface": {"generator": "tracking.perturbed_source", "seed": int(seed)}}
    return SourceModel(image, pv, f, None, origin)
