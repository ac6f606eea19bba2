"""The Acoustics tab: a synthesis started from the GUI, run locally or on the REST backend, shown in the panel."""

from __future__ import annotations

import io

import numpy as np
import pytest
from scipy.io import wavfile

from workbench.app.view import WorkbenchApp


@pytest.fixture
def app(tmp_path):
    a = WorkbenchApp(port=0, work_dir=tmp_path)
    yield a
    a.stop()


def _run(panel, vowel="a", duration=0.3):
    panel.source.value = vowel
    panel.duration.value = duration
    panel.button.value = True  # the click
    assert panel._thread is not None
    panel._thread.join(120.0)
    assert panel.result is not None, panel.status.content
    return panel.result


def test_local_synthesis_of_a_shows_formants_spectrum_and_audio(app):
    res = _run(app.acoustics, "a", 0.3)
    fs, audio = wavfile.read(io.BytesIO(res.wav))
    assert fs == 44100 and audio.shape[0] == pytest.approx(0.3 * fs, abs=2)
    # /a/: F1 and F2 in the region of Peterson & Barney's male /a/ (730, 1090 Hz)
    f1, f2 = res.formants[:2]
    assert 550 < f1 < 950 and 850 < f2 < 1500
    # the spectrum shown is the audio's: its strongest peak below 1.5 kHz sits near a harmonic of f0
    x = audio.astype(float)
    spec = np.abs(np.fft.rfft(x[x.size // 2 :] * np.hanning(x.size - x.size // 2)))
    freqs = np.fft.rfftfreq(x.size - x.size // 2, 1 / fs)
    band = freqs < 1500
    peak = freqs[band][np.argmax(spec[band])]
    shown_peak = res.freqs[res.freqs < 1500][np.argmax(res.level_db[res.freqs < 1500])]
    assert abs(peak - shown_peak) < res.f0 * 0.6
    assert app.acoustics.progress.value == 100.0
    assert "audio controls" in app.acoustics.player.content
    assert np.allclose(app.acoustics.plot.data[0], res.freqs)


def test_bad_area_function_input_is_refused(app, tmp_path):
    panel = app.acoustics
    panel.source.value = "CSV file"
    panel.csv_path.value = str(tmp_path / "missing.csv")
    panel.button.value = True
    assert panel._thread is None and panel.result is None


def test_backend_run_gives_the_same_sound_as_the_local_one(tmp_path):
    main = pytest.importorskip("server.main")
    from server.client import Client

    handle = main.start_background(host="127.0.0.1", port=0, data_dir=tmp_path / "server", workers=1)
    try:
        with Client(handle.url, handle.token) as client:
            app = WorkbenchApp(port=0, work_dir=tmp_path / "app", api_client=client)
            try:
                remote = _run(app.acoustics, "i", 0.2)
                assert remote.where == "backend" and remote.run_id
                from workbench.app.acoustics_panel import synthesize_locally

                local = synthesize_locally({"vowel": "i", "duration_s": 0.2}, lambda *a: None)
                _, a_remote = wavfile.read(io.BytesIO(remote.wav))
                _, a_local = wavfile.read(io.BytesIO(local.wav))
                assert np.array_equal(a_remote, a_local)
                assert np.allclose(remote.formants, local.formants)
            finally:
                app.stop()
    finally:
        handle.stop()
