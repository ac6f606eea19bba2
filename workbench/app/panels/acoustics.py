"""Acoustics tab: vowel synthesis from an area function, played in the browser, with spectrum and formants.

The area function is a built-in vowel (/a/, /i/, /u/, :func:`workbench.acoustics.vowel_area_function`),
the area function of the built-in airway (:func:`workbench.acoustics.default_airway`, 20 planes) or an
uploaded CSV (``length_cm,area_cm2`` or ``position_cm,area_cm2``, see
:func:`workbench.acoustics.load_area_csv`). A synthesis (two-mass glottis + time-domain tract) runs in the
panel's worker thread, or on the backend as run kind ``acoustic_synth`` when the REST API is attached and
"Run on the backend" is ticked. The sound plays in the browser through an HTML ``<audio>`` element with a
``data:audio/wav`` URL; the spectrum (Welch, dB) with the LPC envelope and the measured formants is a PNG
image; the F1-F4 table sits beside the Peterson & Barney (1952) male norms for the built-in vowels.
"""

from __future__ import annotations

import base64
import io
import json
import logging
import tempfile
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from workbench.app.panels.base import PanelActions
from workbench.errors import FormatError, InputError, WorkbenchError
from workbench.types import FloatArray

log = logging.getLogger(__name__)

VOWELS = {"/a/": "a", "/i/": "i", "/u/": "u"}
AIRWAY = "built-in airway"
UPLOADED = "uploaded CSV"
#: Largest area-function CSV accepted from the browser, bytes.
MAX_CSV_BYTES = 1 << 20


@dataclass
class SynthResult:
    """One synthesis: audio (n,) float in [-1, 1] at ``fs`` Hz, formants (4,) Hz, spectrum (F,) Hz / dB."""

    audio: FloatArray
    fs: int
    formants: FloatArray
    freqs: FloatArray
    level_db: FloatArray
    f0: float
    source: str  #: "local" or "backend run <id>"
    name: str


def wav_bytes(audio: np.ndarray, fs: int) -> bytes:
    """16-bit PCM mono WAV file contents of ``audio`` (n,) float in [-1, 1]."""
    from scipy.io import wavfile

    x = np.asarray(audio, dtype=float).reshape(-1)
    if x.size == 0 or not np.all(np.isfinite(x)):
        raise InputError("audio must be non-empty and finite", "audio")
    buf = io.BytesIO()
    wavfile.write(buf, int(fs), (np.clip(x, -1.0, 1.0) * 32767).astype(np.int16))
    return buf.getvalue()


def read_wav_bytes(data: bytes) -> tuple[FloatArray, int]:
    """(audio (n,) float in [-1, 1], fs) from 16-bit PCM WAV contents."""
    from scipy.io import wavfile

    try:
        fs, pcm = wavfile.read(io.BytesIO(data))
    except ValueError as exc:
        raise FormatError(f"not a WAV file: {exc}", "audio") from None
    x = np.asarray(pcm, dtype=float)
    if pcm.dtype == np.int16:
        x = x / 32767.0
    return x.reshape(-1), int(fs)


def audio_html(wav: bytes) -> str:
    """An HTML ``<audio>`` player for WAV contents (embedded as a base64 data URL)."""
    b64 = base64.b64encode(wav).decode("ascii")
    return (
        f'<audio controls preload="auto" style="width: 100%" data-bytes="{len(wav)}" '
        f'src="data:audio/wav;base64,{b64}"></audio>'
    )


def formant_markdown(formants: np.ndarray, reference: tuple[float, ...] | None = None) -> str:
    """F1-F4 table (Hz); with a reference (Peterson & Barney F1-F3), its values and the differences in %."""
    f = np.asarray(formants, dtype=float).reshape(-1)
    head = "| | " + " | ".join(f"F{i + 1}" for i in range(f.size)) + " |"
    sep = "|---|" + "---:|" * f.size
    rows = [
        head,
        sep,
        "| measured (Hz) | " + " | ".join("-" if not np.isfinite(v) else f"{v:.0f}" for v in f) + " |",
    ]
    if reference is not None:
        ref = list(reference) + [np.nan] * (f.size - len(reference))
        rows.append(
            "| Peterson & Barney (Hz) | "
            + " | ".join("-" if not np.isfinite(r) else f"{r:.0f}" for r in ref)
            + " |"
        )
        rows.append(
            "| difference | "
            + " | ".join(
                "-" if not (np.isfinite(r) and np.isfinite(v)) else f"{100 * (v - r) / r:+.0f} %"
                for v, r in zip(f, ref)
            )
            + " |"
        )
    return "\n".join(rows)


def spectrum_image(
    freqs: np.ndarray,
    level_db: np.ndarray,
    formants: np.ndarray,
    envelope: tuple[np.ndarray, np.ndarray] | None = None,
    title: str = "",
    fmax: float = 5500.0,
) -> np.ndarray:
    """The spectrum (dB) with the LPC envelope and formant lines: (h, w, 3) uint8 RGB."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    from workbench.app.panels.runs import _figure_rgb

    f = np.asarray(freqs, dtype=float)
    keep = f <= fmax
    fig = Figure(figsize=(4.8, 2.8), dpi=100)
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(f[keep], np.asarray(level_db, dtype=float)[keep], lw=0.8, color="#495057", label="spectrum")
    if envelope is not None:
        ef, edb = envelope
        k = ef <= fmax
        ax.plot(ef[k], edb[k], lw=1.6, color="#1c7ed6", label="LPC envelope")
    for i, fr in enumerate(np.asarray(formants, dtype=float)):
        if np.isfinite(fr):
            ax.axvline(fr, color="#e8590c", lw=1.0, ls="--")
            ax.text(fr, 2.0, f"F{i + 1}", color="#e8590c", fontsize=8, ha="center", va="bottom")
    ax.set_xlim(0, fmax)
    ax.set_ylim(-80, 8)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("level (dB)")
    if title:
        ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    return _figure_rgb(fig)


def area_from_csv_bytes(name: str, content: bytes) -> Any:
    """Parse an uploaded area-function CSV (FormatError naming ``name`` when malformed)."""
    from workbench.acoustics import load_area_csv

    if len(content) > MAX_CSV_BYTES:
        raise FormatError(f"{len(content)} bytes; area-function files are limited to {MAX_CSV_BYTES}", name)
    stem = Path(name).stem or "upload"
    with tempfile.TemporaryDirectory(prefix="workbench-area-") as d:
        p = Path(d) / f"{stem}.csv"
        p.write_bytes(content)
        try:
            return load_area_csv(p)
        except FormatError as exc:
            raise FormatError(exc.problem, name) from None


def synthesize_local(
    af: Any,
    duration: float,
    *,
    tension_q: float = 0.6,
    fs: int = 44100,
    progress: Callable[[float, str], None] | None = None,
) -> SynthResult:
    """Synthesise ``af`` here: audio, formants (Burg LPC over the second half), spectrum."""
    import workbench.acoustics as ac

    report = progress or (lambda f, m: None)
    duration = float(duration)
    if not np.isfinite(duration) or duration <= 0.05 or duration > 5.0:
        raise InputError(f"duration must be in (0.05, 5] s, got {duration}", "duration")
    report(0.1, "synthesising")
    res = ac.simulate(af, duration, fs=fs, glottis=ac.TwoMassGlottis(q=float(tension_q)))
    report(0.8, "measuring formants")
    formants = ac.measure_formants(res.audio, res.fs, n_formants=4, start=0.5 * duration)
    freqs, level = ac.spectrum(res.audio, res.fs, start=0.5 * duration)
    report(1.0, "done")
    return SynthResult(
        res.audio,
        int(res.fs),
        np.asarray(formants, dtype=float),
        freqs,
        level,
        float(res.f0),
        "local",
        getattr(af, "name", "") or "area function",
    )


class AcousticsPanel(PanelActions):
    """The "Acoustics" tab (see the module docstring). ``result`` holds the last :class:`SynthResult`."""

    ACTION = "acoustics action"

    TAB = "Acoustics"

    def __init__(self, backend: Any = None) -> None:
        self.backend = backend  # a runs.BackendLink or None
        self.app: Any = None
        self.result: SynthResult | None = None
        self.uploaded: Any = None
        self.last_error: str | None = None
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="acoustics")

    def install(self, app: Any, tabs: Any) -> AcousticsPanel:
        import viser

        self.app = app
        gui = app.server.gui
        with tabs.add_tab(self.TAB, icon=viser.Icon.WAVE_SINE):
            self.choice = gui.add_dropdown("Area function", (*VOWELS, AIRWAY, UPLOADED), initial_value="/a/")
            self.upload = gui.add_upload_button("Upload area CSV")
            self.upload.on_upload(
                lambda ev: self._guard(
                    lambda: self.load_csv(self.upload.value.name, self.upload.value.content), ev.client
                )
            )
            self.duration = gui.add_number("Duration (s)", 0.5, min=0.1, max=5.0, step=0.1)
            self.tension = gui.add_slider("Glottal tension q", 0.2, 3.0, 0.05, 0.6)
            self.use_backend = gui.add_checkbox(
                "Run on the backend", False, disabled=True, hint="needs the REST API (workbench serve)"
            )
            self.synth_button = gui.add_button("Synthesize", icon=viser.Icon.PLAYER_PLAY)
            self.synth_button.on_click(lambda ev: self._guard(self.synthesize, ev.client))
            self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
            self.status = gui.add_markdown("Choose an area function and press Synthesize.")
            self.player = gui.add_html("")
            self.plot = gui.add_image(np.zeros((2, 2, 3), np.uint8), format="png", visible=False)
            self.table = gui.add_markdown("")
        if self.backend is not None:
            self.backend.on_change(self._backend_changed)
            self._backend_changed()
        return self

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)

    def _backend_changed(self) -> None:
        self.use_backend.disabled = not (self.backend is not None and self.backend.attached)

    def _report(self, fut: Future, client: Any) -> None:
        exc = None if fut.cancelled() else fut.exception()
        if exc is not None:
            if not isinstance(exc, WorkbenchError):
                log.error("synthesis failed", exc_info=exc)
            self._notify(client, "Synthesis failed", str(exc), error=True)

    # --- inputs ------------------------------------------------------------------------------------
    def load_csv(self, name: str, content: bytes) -> Any:
        """Use an uploaded area-function CSV (selects it); FormatError leaves the previous one in place."""
        af = area_from_csv_bytes(name, content)
        self.uploaded = af
        self.choice.value = UPLOADED
        self.status.content = f"Loaded **{name}**: {af.n_sections} sections, {100 * af.length:.1f} cm."
        return af

    def area_function(self) -> Any:
        """The chosen area function (SI)."""
        import workbench.acoustics as ac

        c = self.choice.value
        if c in VOWELS:
            return ac.vowel_area_function(VOWELS[c])
        if c == AIRWAY:
            return ac.area_function_from_airway(ac.default_airway(), n_planes=20)
        if self.uploaded is None:
            raise InputError("upload an area-function CSV first", "area function")
        return self.uploaded

    # --- synthesis ---------------------------------------------------------------------------------
    def synthesize(self, via_backend: bool | None = None) -> Future:
        """Synthesise the chosen area function (worker thread or backend run); Future -> SynthResult."""
        backend = bool(self.use_backend.value) if via_backend is None else bool(via_backend)
        if backend and (self.backend is None or not self.backend.attached):
            raise InputError("no REST API attached: start the app with `workbench serve`", "backend")
        choice = self.choice.value
        af = self.area_function()
        duration = float(self.duration.value)
        q = float(self.tension.value)
        self.progress.value = 0.0
        self.progress.visible = True
        self.synth_button.disabled = True
        self.status.content = (
            f"Synthesising {choice} ({duration:g} s) {'on the backend' if backend else ''}..."
        )

        def progress(frac: float, msg: str) -> None:
            self.progress.value = float(np.clip(100.0 * frac, 0.0, 100.0))
            self.status.content = f"{choice}: {msg}"

        def work() -> SynthResult:
            try:
                if backend:
                    res = self._synthesize_backend(choice, af, duration, q, progress)
                else:
                    res = synthesize_local(af, duration, tension_q=q, progress=progress)
                res.name = choice
                self.show(res)
                return res
            except Exception:
                self.status.content = "Synthesis failed."
                raise
            finally:
                self.progress.visible = False
                self.synth_button.disabled = False

        return self._pool.submit(work)

    def _synthesize_backend(
        self, choice: str, af: Any, duration: float, q: float, progress: Callable[[float, str], None]
    ) -> SynthResult:
        params: dict[str, Any] = {"duration_s": duration, "tension_q": q}
        if choice in VOWELS:
            params["vowel"] = VOWELS[choice]
        else:
            if not af.is_static:
                raise InputError("the backend synthesises static area functions only", "area function")
            params["area_function"] = {
                "areas_cm2": (np.asarray(af.areas) * 1e4).tolist(),
                "lengths_cm": (np.asarray(af.lengths) * 1e2).tolist(),
            }
        link = self.backend
        run_id = link.submit("acoustic_synth", params)
        st = link.wait(
            run_id,
            lambda s: progress(
                0.95 * float(s.get("progress") or 0.0),
                f"backend run {run_id[:8]}: {s.get('message') or s['state']}",
            ),
        )
        if st["state"] != "succeeded":
            raise WorkbenchError(f"backend run {run_id} {st['state']}: {st.get('error') or ''}")
        client = link.need()
        audio, fs = read_wav_bytes(client.download(run_id, "vowel.wav"))
        spec = json.loads(client.download(run_id, "spectrum.json"))
        result = st.get("result") or {}
        formants = np.asarray(result.get("formants_hz", [np.nan] * 4), dtype=float)
        progress(1.0, "done")
        return SynthResult(
            audio,
            fs,
            formants,
            np.asarray(spec["freqs_hz"], dtype=float),
            np.asarray(spec["level_db"], dtype=float),
            float(result.get("f0_hz", 0.0)),
            f"backend run {run_id}",
            choice,
        )

    def show(self, res: SynthResult) -> None:
        """Put a result in the tab: audio player, spectrum plot, formant table."""
        import workbench.acoustics as ac

        self.result = res
        duration = res.audio.size / res.fs
        try:
            env = ac.lpc_envelope(res.audio, res.fs, start=0.5 * duration)
        except WorkbenchError:
            env = None
        self.player.content = audio_html(wav_bytes(res.audio, res.fs))
        self.plot.image = spectrum_image(
            res.freqs, res.level_db, res.formants, env, title=f"{res.name}: f0 {res.f0:.0f} Hz ({res.source})"
        )
        self.plot.visible = True
        ref = ac.PETERSON_BARNEY_MALE.get(VOWELS.get(res.name, ""), None)
        self.table.content = formant_markdown(res.formants, ref)
        self.status.content = (
            f"**{res.name}**: {duration:.2f} s at {res.fs} Hz, f0 {res.f0:.0f} Hz ({res.source})."
        )
