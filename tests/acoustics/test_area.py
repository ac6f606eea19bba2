"""Area functions: CSV layouts (cm, cm^2 <-> SI), validation, resampling."""

from __future__ import annotations

import numpy as np
import pytest

from workbench.acoustics.area import AreaFunction, load_area_csv, save_area_csv, uniform_tube
from workbench.errors import FormatError, InputError


def test_length_csv_round_trip(tmp_path):
    af = AreaFunction(np.array([0.01, 0.02, 0.005]), np.array([1e-4, 2.5e-4, 0.5e-4]))
    path = tmp_path / "a.csv"
    save_area_csv(af, path)
    text = path.read_text()
    assert "length_cm,area_cm2" in text and "\n2,2.5\n" in text  # cm and cm^2 in the file
    back = load_area_csv(path)
    np.testing.assert_allclose(back.lengths, af.lengths)
    np.testing.assert_allclose(back.areas, af.areas)


def test_position_csv_gives_mean_area_sections(tmp_path):
    path = tmp_path / "p.csv"
    path.write_text("# planes\nposition_cm,area_cm2\n0,1\n2,3\n5,3\n")
    af = load_area_csv(path)
    np.testing.assert_allclose(af.lengths, [0.02, 0.03])
    np.testing.assert_allclose(af.areas, [2e-4, 3e-4])
    assert af.length == pytest.approx(0.05)


def test_time_varying_csv(tmp_path):
    af = AreaFunction(np.full(3, 0.01), np.array([[1e-4, 2e-4, 3e-4], [3e-4, 2e-4, 1e-4]]), np.array([0.0, 0.1]))
    path = tmp_path / "t.csv"
    save_area_csv(af, path)
    back = load_area_csv(path)
    np.testing.assert_allclose(back.areas, af.areas)
    np.testing.assert_allclose(back.times, [0.0, 0.1])
    np.testing.assert_allclose(back.static_areas(0.05), [2e-4, 2e-4, 2e-4])


@pytest.mark.parametrize("content, word", [
    ("x,y\n1,2\n", "header"),
    ("length_cm,area_cm2\n1,abc\n", "line 2"),
    ("length_cm,area_cm2\n1\n", "line 2"),
    ("length_cm,area_cm2\n", "no data"),
    ("length_cm,area_cm2\n0,1\n", "lengths"),
    ("position_cm,area_cm2\n0,1\n0,1\n", "increase"),
])
def test_bad_csv_names_file_and_problem(tmp_path, content, word):
    path = tmp_path / "bad.csv"
    path.write_text(content)
    with pytest.raises(FormatError) as exc:
        load_area_csv(path)
    assert "bad.csv" in str(exc.value) and word in str(exc.value)


def test_missing_file():
    with pytest.raises(FormatError, match="not found"):
        load_area_csv("/nonexistent/area.csv")


def test_validation():
    with pytest.raises(InputError):
        AreaFunction(np.array([0.01, -0.01]), np.array([1e-4, 1e-4]))
    with pytest.raises(InputError):
        AreaFunction(np.array([0.01]), np.array([1e-4, 1e-4]))
    with pytest.raises(InputError):
        AreaFunction(np.array([0.01]), np.array([[1e-4], [2e-4]]))  # frames without times


def test_resample_preserves_volume_and_length():
    rng = np.random.default_rng(1)
    af = AreaFunction(rng.uniform(0.002, 0.01, 17), rng.uniform(0.5e-4, 5e-4, 17))
    r = af.resample(40)
    assert r.n_sections == 40
    assert r.length == pytest.approx(af.length)
    assert np.sum(r.lengths * r.areas) == pytest.approx(np.sum(af.lengths * af.areas))
    np.testing.assert_allclose(uniform_tube(0.175, 3e-4, 10).resample(7).areas, 3e-4)
