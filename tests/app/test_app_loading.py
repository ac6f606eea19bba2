"""Loading panel: uploads (NIfTI, zip of a DICOM series), bad uploads, cohort examples, the serve command."""

from __future__ import annotations

import argparse
import io
import zipfile

import numpy as np
import pytest

from workbench.app import loading
from workbench.errors import FormatError, InputError


def _zip(files: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name, data in files.items():
            zf.writestr(name, data)
    return buf.getvalue()


def test_nifti_upload_reads_the_same_volume(blob_files):
    from workbench.imaging.io import read_volume

    path = blob_files["target"]["image"]
    ref = read_volume(path)
    got = loading.volume_from_upload("scan.nii.gz", path.read_bytes())
    assert np.array_equal(got.data, ref.data) and np.allclose(got.affine, ref.affine)
    # the same file inside a zip
    got2 = loading.volume_from_upload("scan.zip", _zip({"scan.nii.gz": path.read_bytes()}))
    assert np.array_equal(got2.data, ref.data)


@pytest.mark.shared_data
def test_dicom_series_zip_upload_matches_reading_the_folder(ct_headsq_dir):
    from workbench.imaging.io import read_volume

    files = sorted(ct_headsq_dir.iterdir())
    content = _zip({f"series/{p.name}": p.read_bytes() for p in files})
    got = loading.volume_from_upload("head.zip", content)
    ref = read_volume(ct_headsq_dir)
    assert got.shape == ref.shape and np.array_equal(got.data, ref.data)
    assert np.allclose(got.affine, ref.affine)


@pytest.mark.parametrize(
    ("name", "content", "error", "match"),
    [
        ("scan.nii.gz", b"", InputError, "empty"),
        ("scan.txt", b"hello", FormatError, "unsupported volume type"),
        ("scan.zip", b"not a zip", FormatError, "not a valid zip"),
        ("scan.zip", None, FormatError, "escapes the archive"),
        ("scan.nii.gz", b"\x00" * 400, FormatError, "^scan.nii.gz: .*corrupt"),
    ],
    ids=["empty", "suffix", "bad-zip", "zip-slip", "corrupt"],
)
def test_bad_uploads_are_refused_with_a_clear_error(name, content, error, match):
    if content is None:
        content = _zip({"../evil.nii": b"x"})
    with pytest.raises(error, match=match):
        loading.volume_from_upload(name, content)


def test_paths_missing_or_empty_are_input_errors(tmp_path):
    with pytest.raises(InputError, match="no path given"):
        loading.read_volume_path("  ")
    with pytest.raises(InputError, match="no such file"):
        loading.read_volume_path(tmp_path / "missing.nii.gz")
    with pytest.raises(InputError, match="source surface"):
        loading.source_from_paths(tmp_path, "")


def test_cohort_examples_list_subjects(tmp_path, blob_files):
    import json

    (tmp_path / "F01").mkdir()
    (tmp_path / "F01" / "subject.json").write_text("{}")
    (tmp_path / "cohort.json").write_text(
        json.dumps(
            {
                "format": "workbench.cohort",
                "version": 1,
                "seed": 0,
                "subjects": [
                    {
                        "id": "F01",
                        "group": "female",
                        "image": str(blob_files["target"]["image"]),
                        "labels": str(blob_files["target"]["labels"]),
                        "surface": str(blob_files["target"]["surface"]),
                        "description": "F01/subject.json",
                    }
                ],
            }
        )
    )
    ex = loading.cohort_examples(tmp_path)
    assert [e.id for e in ex] == ["F01"]
    image, truth = loading.load_example_target(ex[0])
    assert image.shape == (48, 48, 40) and truth.labels is not None and truth.vertices is not None
    assert loading.cohort_examples(tmp_path / "nothing") == []


def test_serve_refuses_a_public_host_without_allow_remote(capsys):
    from workbench.app.cli import _cmd_serve

    args = argparse.Namespace(
        host="192.0.2.10", port=0, api_port=0, no_api=True, cohort=None, data_dir=None, allow_remote=False
    )
    assert _cmd_serve(args) == 2
    assert "--allow-remote" in capsys.readouterr().out
