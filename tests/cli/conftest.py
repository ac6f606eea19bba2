"""Inputs of the command-line tests: a small synthetic source/target pair on disk, broken variants of
it (a surface in metres, a far-away target, an open surface, NIfTI headers that lie) and helpers that
run ``workbench.cli.main`` and snapshot output folders."""

from __future__ import annotations

import gzip
import hashlib
import json
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from workbench.cli import main


@dataclass
class Run:
    """Exit code and captured output of one ``workbench`` call."""

    code: int
    out: str
    err: str

    @property
    def err_lines(self) -> list[str]:
        return [line for line in self.err.splitlines() if line.strip()]


@pytest.fixture
def run(capsys: pytest.CaptureFixture[str]):
    """``run(*argv)`` -> :class:`Run` of ``workbench.cli.main(argv)`` in this process."""

    def call(*argv: object) -> Run:
        capsys.readouterr()
        code = main([str(a) for a in argv])
        cap = capsys.readouterr()
        return Run(code, cap.out, cap.err)

    return call


def snapshot(folder: Path) -> dict[str, str] | None:
    """{relative path: sha256} of every file under ``folder`` (None when it does not exist)."""
    if not folder.exists():
        return None
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def lying_nifti(path: Path, dims: tuple[int, int, int] = (1200, 1200, 1200)) -> Path:
    """A real NIfTI-1 file of 2 x 2 x 2 float32 voxels whose header then claims ``dims``."""
    import nibabel as nib

    raw = bytearray(nib.Nifti1Image(np.zeros((2, 2, 2), np.float32), np.eye(4)).to_bytes())
    struct.pack_into("<8h", raw, 40, 3, *dims, 1, 1, 1, 1)
    data = gzip.compress(bytes(raw)) if path.name.endswith(".gz") else bytes(raw)
    path.write_bytes(data)
    return path


#: engine settings that keep a registration on the small pair to about a second
FAST = ["--preset", "thesis", "--n-vertices", "642", "--clusters", "30", "--radius-mm", "6", "--profile-length", "16",
        "--search-range", "3", "--init-iterations", "4", "--deform-iterations", "4"]


@pytest.fixture(scope="session")
def seg(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Files of a synthetic segmentation case (1.5 mm voxels, a 34 mm blob: inside the 30-120 mm range
    of a tongue) and broken variants, by name."""
    from workbench.imaging.io import write_surface, write_volume
    from workbench.imaging.volume import Volume
    from workbench.segmentation.synthetic import blob_subject

    d = tmp_path_factory.mktemp("cli-inputs")
    src = blob_subject((40, 40, 34), 1.5, (17.0, 13.0, 11.0), seed=0)
    tgt = blob_subject((40, 40, 34), 1.5, (18.0, 12.5, 10.5), (1.5, -1.0, 0.5), seed=1)
    files = {"src_image": d / "src.nii.gz", "src_surface": d / "src.ply", "target": d / "tgt.nii.gz",
             "target_labels": d / "tgt_labels.nii.gz", "target_surface": d / "tgt.ply"}
    write_volume(src.image, files["src_image"])
    write_surface(src.vertices, src.faces, files["src_surface"])
    write_volume(tgt.image, files["target"])
    write_volume(tgt.labels, files["target_labels"])
    write_surface(tgt.vertices, tgt.faces, files["target_surface"])
    # the surface in metres instead of mm
    files["src_metres"] = d / "src_metres.ply"
    write_surface(src.vertices * 1e-3, src.faces, files["src_metres"])
    # the target moved 500 mm away by its affine
    far = tgt.image.affine.copy()
    far[:3, 3] += [500.0, 0.0, 0.0]
    files["target_far"] = d / "tgt_far.nii.gz"
    write_volume(Volume(tgt.image.data, far, {}), files["target_far"])
    # an open surface (the first 20 triangles removed): written as raw ASCII PLY
    files["src_open"] = d / "src_open.ply"
    v, f = src.vertices, src.faces[20:]
    files["src_open"].write_text("ply\nformat ascii 1.0\n" f"element vertex {len(v)}\nproperty float x\nproperty float y\n"
                                 f"property float z\nelement face {len(f)}\nproperty list uchar int vertex_indices\n"
                                 "end_header\n" + "".join(f"{a} {b} {c}\n" for a, b, c in v)
                                 + "".join(f"3 {a} {b} {c}\n" for a, b, c in f))
    # a label map of another shape, a corrupt surface and NIfTI files whose headers lie
    files["labels_small"] = d / "labels_small.nii.gz"
    write_volume(Volume(np.zeros((10, 10, 10), np.uint8), np.eye(4), {}), files["labels_small"])
    files["corrupt_ply"] = d / "corrupt.ply"
    files["corrupt_ply"].write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99999\n\x00\x01")
    files["liar"] = lying_nifti(d / "liar.nii")
    files["liar_gz"] = lying_nifti(d / "liar.nii.gz")
    files["liar_mha"] = d / "liar.mha"
    files["liar_mha"].write_bytes(b"ObjectType = Image\nNDims = 3\nDimSize = 5000 5000 5000\nElementType = MET_FLOAT\n"
                                  b"ElementDataFile = LOCAL\n" + bytes(64))
    files["liar_nrrd"] = d / "liar.nrrd"
    files["liar_nrrd"].write_bytes(b"NRRD0004\ntype: float\ndimension: 3\nsizes: 5000 5000 5000\nencoding: raw\n\n"
                                   + bytes(64))
    # clicks
    for name, doc in {"clicks_strings": [["a", "b", "c"]], "clicks_null": [[None, 0, 0]],
                      "clicks_short": [[1.0, 2.0]], "clicks_stiff": [{"point": [0.0, 0.0, 0.0], "stiffness": 5}],
                      "clicks_bool": {"clicks": [[True, 0, 0]]}}.items():
        files[name] = d / f"{name}.json"
        files[name].write_text(json.dumps(doc))
    files["clicks_broken"] = d / "clicks_broken.json"
    files["clicks_broken"].write_text("[[1, 2, 3]")
    # area functions: a closed section, a section 1e9 cm long
    rows = "".join(f"0.5,{a}\n" for a in [1.5] * 10 + [0.0] + [2.0] * 20)
    files["area_zero"] = d / "area_zero.csv"
    files["area_zero"].write_text("length_cm,area_cm2\n" + rows)
    files["area_huge"] = d / "area_huge.csv"
    files["area_huge"].write_text("length_cm,area_cm2\n0.5,1.5\n1e9,2.0\n0.5,3.0\n")
    # point trajectories with a short row and with text in a coordinate
    head = "point,time,x,y,z\n0,0.0,1,2,3\n"
    files["csv_short"] = d / "short.csv"
    files["csv_short"].write_text(head + "0,0.1,1,2\n")
    files["csv_text"] = d / "text.csv"
    files["csv_text"].write_text(head + "0,0.1,1,two,3\n")
    files["a_file"] = d / "a_file.txt"
    files["a_file"].write_text("not a folder")
    files["user_folder"] = d / "user_folder"
    files["user_folder"].mkdir()
    (files["user_folder"] / "thesis.tex").write_text("precious")
    return files
