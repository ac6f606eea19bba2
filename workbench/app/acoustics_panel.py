"""The Acoustics tab of the browser app: synthesize a vowel from an area function, play it, show its
spectrum and formants, with a progress bar per run.

Runs go to the REST backend (run kind ``acoustic_synth``) when the app was started with one (``workbench
serve``); otherwise the same functions run in a background thread of the app. GUI callbacks only start
the run; they never wait for it.
"""

from __future__ import annotations

import base64
import json
import logging
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from workbench.errors import InputError, WorkbenchError

log = logging.getLogger(__name__)

VOWELS = ("a", "i", "u")
#: Polling period of a backend run's status, s.
POLL_S = 0.2


@dataclass
class SynthResult:
    """One synthesis: WAV bytes, spectrum (freqs Hz, level dB), formants Hz, f0 Hz."""

    wav: bytes
    freqs: np.ndarray
    level_db: np.ndarray
    formants: list[float]
    f0: float
    where: str
    run_id: str | None = None
    seconds: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)


def area_params(source: str, csv_path: str = "") -> dict[str, Any]:
    """Backend parameters describing the area function: a built-in vowel or a CSV file (cm, cm^2)."""
    if source in VOWELS:
        return {"vowel": source}
    if source != "CSV file":
        raise InputError(f"unknown area function {source!r}", "area function")
    from workbench.acoustics import load_area_csv

    if not csv_path.strip():
        raise InputError("no path given for the area-function CSV", "area function")
    p = Path(csv_path).expanduser()
    if not p.is_file():
        raise InputError("no such file", str(p))
    af = load_area_csv(p)
    areas = np.asarray(af.areas, dtype=float)
    if areas.ndim != 1:
        raise InputError("a time-varying area function cannot be synthesized from this panel", str(p))
    return {
        "area_function": {
            "lengths_cm": (np.asarray(af.lengths) * 100).tolist(),
            "areas_cm2": (areas * 1e4).tolist(),
        }
    }


def synthesize_locally(params: dict[str, Any], progress: Any) -> SynthResult:
    """The backend's ``acoustic_synth`` computation, in this process (progress(fraction, message))."""
    import tempfile

    import workbench.acoustics as ac
    from workbench.acoustics.timedomain import write_wav

    t0 = time.monotonic()
    if "vowel" in params:
        af = ac.vowel_area_function(params["vowel"])
    else:
        a = params["area_function"]
        af = ac.AreaFunction(
            np.asarray(a["lengths_cm"]) * 1e-2, np.asarray(a["areas_cm2"]) * 1e-4, name="custom"
        )
    duration = float(params.get("duration_s", 0.5))
    progress(0.05, "synthesising")
    res = ac.simulate(af, duration)
    progress(0.8, "measuring formants")
    formants = ac.measure_formants(res.audio, res.fs, n_formants=4, start=0.5 * duration)
    freqs, level = ac.spectrum(res.audio, res.fs, start=0.5 * duration)
    keep = freqs <= 6000.0
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "vowel.wav"
        write_wav(path, res.audio, res.fs)
        wav = path.read_bytes()
    progress(1.0, "done")
    return SynthResult(
        wav,
        freqs[keep],
        level[keep],
        [float(f) for f in formants],
        float(res.f0),
        "this process",
        seconds=time.monotonic() - t0,
    )


def synthesize_on_backend(client: Any, params: dict[str, Any], progress: Any) -> SynthResult:
    """Submit an ``acoustic_synth`` run to the backend, follow its progress, fetch its artifacts."""
    t0 = time.monotonic()
    run_id = client.submit_run("acoustic_synth", params)
    while True:
        st = client.status(run_id)
        progress(float(st.get("progress", 0.0)), str(st.get("message", st["state"])), run_id)
        if st["state"] in ("succeeded", "failed", "cancelled", "interrupted"):
            break
        time.sleep(POLL_S)
    if st["state"] != "succeeded":
        raise WorkbenchError(f"backend run {run_id} {st['state']}: {st.get('error') or st.get('message')}")
    wav = client.download(run_id, "vowel.wav")
    spec = json.loads(client.download(run_id, "spectrum.json"))
    result = st.get("result") or {}
    return SynthResult(
        wav,
        np.asarray(spec["freqs_hz"], dtype=float),
        np.asarray(spec["level_db"], dtype=float),
        [float(f) for f in result.get("formants_hz", [])],
        float(result.get("f0_hz", float("nan"))),
        "backend",
        run_id,
        time.monotonic() - t0,
    )


class AcousticsPanel:
    """Builds the Acoustics tab inside the current GUI container of ``server`` (a viser server)."""

    def __init__(self, server: Any, client: Any = None, notify: Any = None) -> None:
        self.server = server
        self.client = client
        self.notify = notify or (lambda *a, **k: None)
        self.result: SynthResult | None = None
        self._thread: threading.Thread | None = None
        gui = server.gui
        where = "the backend" if client is not None else "this process (no backend connected)"
        gui.add_markdown(f"Synthesis of a vowel (two-mass glottis, time-domain tract) runs in {where}.")
        self.source = gui.add_dropdown("Area function", (*VOWELS, "CSV file"), initial_value="a")
        self.csv_path = gui.add_text("CSV path (cm, cm²)", initial_value="")
        self.duration = gui.add_number("Duration (s)", 0.5, min=0.05, max=5.0, step=0.05)
        self.button = gui.add_button("Synthesize")
        self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
        self.status = gui.add_markdown("")
        self.player = gui.add_html("")
        self.download_button = gui.add_button("Download WAV", disabled=True)
        x = np.array([0.0, 1.0])
        self.plot = gui.add_uplot(
            (x, np.array([np.nan, np.nan])),
            ({"label": "Hz"}, {"label": "level (dB)", "stroke": "#7048e8", "width": 1}),
            title="Spectrum",
            aspect=1.6,
            scales={"x": {"time": False}},
        )
        self.button.on_click(lambda ev: self.start(ev.client))
        self.download_button.on_click(lambda ev: self._download(ev.client))

    @property
    def busy(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self, client: Any = None) -> threading.Thread | None:
        """Start a synthesis with the panel's values (returns the worker thread, or None if refused)."""
        if self.busy:
            self.notify(client, "Busy", "a synthesis is already running", error=True)
            return None
        try:
            params = area_params(str(self.source.value), str(self.csv_path.value))
            duration = float(self.duration.value)
            if not 0 < duration <= 5:
                raise InputError("must be in (0, 5] s", "duration")
            params["duration_s"] = duration
        except WorkbenchError as exc:
            self.notify(client, "Not started", str(exc), error=True)
            return None
        self.progress.visible = True
        self.progress.animated = True
        self.progress.value = 0.0
        self.button.disabled = True
        self._thread = threading.Thread(
            target=self._run, args=(params, client), name="acoustics-run", daemon=True
        )
        self._thread.start()
        return self._thread

    def _report(self, fraction: float, message: str, run_id: str | None = None) -> None:
        self.progress.value = float(np.clip(100.0 * fraction, 0.0, 100.0))
        self.status.content = f"{'run ' + run_id + ': ' if run_id else ''}{message}"

    def _run(self, params: dict[str, Any], client: Any) -> None:
        try:
            if self.client is not None:
                res = synthesize_on_backend(self.client, params, self._report)
            else:
                res = synthesize_locally(params, self._report)
        except Exception as exc:
            log.exception("synthesis failed")
            self.status.content = f"failed: {exc}"
            self.notify(client, "Synthesis failed", str(exc), error=True)
            return
        finally:
            self.button.disabled = False
            self.progress.animated = False
        self.show(res)

    def show(self, res: SynthResult) -> None:
        """Put a result in the panel: formants, spectrum plot, audio player, download."""
        self.result = res
        formants = "  ".join(f"F{i + 1} {f:.0f} Hz" for i, f in enumerate(res.formants))
        self.status.content = f"**Formants** {formants}  \n**f0** {res.f0:.0f} Hz · computed in {res.where} in {res.seconds:.1f} s"
        if res.freqs.size >= 2:
            self.plot.data = (res.freqs.astype(np.float64), res.level_db.astype(np.float64))
        b64 = base64.b64encode(res.wav).decode("ascii")
        self.player.content = f'<audio controls src="data:audio/wav;base64,{b64}"></audio>'
        self.download_button.disabled = False
        self.progress.value = 100.0

    def _download(self, client: Any) -> None:
        if self.result is not None and client is not None:
            client.send_file_download("vowel.wav", self.result.wav)
