"""Formants of audio by Burg LPC, spectra, and formant tables.

The measurement follows the usual recipe of phonetics software: resample to twice the formant
ceiling, pre-emphasise above ``pre_emphasis_from`` Hz, cut Gaussian-windowed frames (physical window
twice the effective ``window_length``), fit an all-pole model of order 2 x ``max_number_of_formants`` by
Burg's method, take the angles of the complex poles as formant frequencies (keeping 50 Hz < F <
ceiling - 50 Hz and, unlike Praat, dropping poles wider than ``max_bandwidth``), and report the median
over frames of each formant index.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from fractions import Fraction

import numpy as np
from scipy.signal import resample_poly, welch

from workbench.errors import InputError


def burg_lpc(frame: np.ndarray, order: int) -> np.ndarray:
    """Burg's method: ``(order + 1,)`` float prediction polynomial a with a[0] = 1 for (L,) ``frame``."""
    x = np.asarray(frame, dtype=float)
    if x.size <= order:
        raise InputError(f"frame of {x.size} samples is too short for order {order}", "frame")
    a = np.array([1.0])
    f = x[1:].copy()  # forward errors
    b = x[:-1].copy()  # backward errors
    for _ in range(order):
        den = np.dot(f, f) + np.dot(b, b)
        k = 0.0 if den <= 0 else -2.0 * np.dot(f, b) / den
        a = np.concatenate([a, [0.0]])
        a = a + k * a[::-1]
        f, b = f[1:] + k * b[1:], b[:-1] + k * f[:-1]
    return a


def lpc_poles_to_formants(a: np.ndarray, fs: float, fmin: float = 50.0, fmax: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Formant frequencies and bandwidths (Hz, increasing frequency) from an LPC polynomial ``a``."""
    roots = np.roots(a)
    roots = roots[np.imag(roots) > 0]
    freqs = np.angle(roots) * fs / (2 * np.pi)
    bw = -np.log(np.maximum(np.abs(roots), 1e-12)) * fs / np.pi
    fmax = fs / 2 - 50.0 if fmax is None else fmax
    keep = (freqs > fmin) & (freqs < fmax)
    order = np.argsort(freqs[keep])
    return freqs[keep][order], bw[keep][order]


def formant_tracks(audio: np.ndarray, fs: float, *, max_number_of_formants: int = 5, max_formant: float = 5000.0,
                   window_length: float = 0.025, time_step: float | None = None,
                   pre_emphasis_from: float = 50.0, max_bandwidth: float | None = 1000.0) -> tuple[np.ndarray, np.ndarray]:
    """Formant tracks: ``(times (T,) s, formants (T, max_number_of_formants) Hz, NaN where absent)``.

    Poles with a bandwidth above ``max_bandwidth`` Hz (None: keep all) are not formants: an all-pole
    model with more poles than the spectrum has resonances places the extra ones with very wide
    bandwidths anywhere in the band.
    """
    x = np.asarray(audio, dtype=float).reshape(-1)
    if x.size == 0 or not np.all(np.isfinite(x)):
        raise InputError("audio must be non-empty and finite", "audio")
    if max_formant <= 0 or max_formant * 2 > fs * 1.0001 + 1e-9 and fs < 2 * max_formant:
        raise InputError(f"max_formant {max_formant} Hz needs a sampling rate >= {2 * max_formant} Hz", "max_formant")
    new_fs = 2.0 * max_formant
    ratio = Fraction(new_fs / fs).limit_denominator(1000)
    y = resample_poly(x, ratio.numerator, ratio.denominator) if ratio != 1 else x
    alpha = np.exp(-2 * np.pi * pre_emphasis_from / new_fs)
    y = np.concatenate([y[:1], y[1:] - alpha * y[:-1]])
    n_win = int(round(2 * window_length * new_fs))
    if y.size < n_win:
        raise InputError(f"audio of {x.size / fs:.3f} s is shorter than the analysis window", "audio")
    step = time_step or window_length / 4
    n_step = max(1, int(round(step * new_fs)))
    centre = (np.arange(n_win) - (n_win - 1) / 2) / n_win
    window = (np.exp(-48.0 * centre**2) - np.exp(-12.0)) / (1.0 - np.exp(-12.0))  # Gaussian, 0 at the ends
    window = np.maximum(window, 0.0)
    order = 2 * max_number_of_formants
    starts = np.arange(0, y.size - n_win + 1, n_step)
    out = np.full((starts.size, max_number_of_formants), np.nan)
    for r, s in enumerate(starts):
        frame = y[s:s + n_win] * window
        if not np.any(frame):
            continue
        fr, bw = lpc_poles_to_formants(burg_lpc(frame, order), new_fs, 50.0, max_formant - 50.0)
        if max_bandwidth is not None:
            fr = fr[bw <= max_bandwidth]
        fr = fr[:max_number_of_formants]
        out[r, : fr.size] = fr
    times = (starts + n_win / 2) / new_fs
    return times, out


def measure_formants(audio: np.ndarray, fs: float, *, n_formants: int = 4, max_formant: float = 5000.0,
                     start: float = 0.0, end: float | None = None, **options) -> np.ndarray:
    """(n_formants,) float Hz: median Burg formants over frames centred in [start, end] s."""
    times, tracks = formant_tracks(audio, fs, max_formant=max_formant, **options)
    end = times[-1] if end is None else end
    sel = (times >= start) & (times <= end)
    if not np.any(sel):
        raise InputError(f"no analysis frame between {start} and {end} s", "start/end")
    med = np.full(n_formants, np.nan)
    for j in range(min(n_formants, tracks.shape[1])):
        col = tracks[sel, j]
        col = col[np.isfinite(col)]
        if col.size:
            med[j] = float(np.median(col))
    return med


def closed_phase_formants(audio: np.ndarray, fs: float, glottal_flow: np.ndarray, *, delay: float = 0.0,
                          n_formants: int = 4, max_formant: float = 5000.0, order: int | None = None,
                          threshold: float = 0.05, margin: float = 0.0005, start: float = 0.0,
                          end: float | None = None, max_bandwidth: float | None = 1000.0) -> np.ndarray:
    """(n_formants,) float Hz: formants from the closed phases of the glottal cycles only.

    Closed-phase covariance LPC (Wong, Markel & Gray 1979): while the glottis is closed the tract rings
    freely with a closed glottal end, so an all-pole model fitted to those samples alone gives the
    resonances of the tract itself, free of the open glottis' load. The audio and ``glottal_flow``
    (n,) m^3/s are resampled to twice ``max_formant``; a sample is closed when the flow ``delay`` s
    earlier (the glottis-to-lips travel time, about L / c) is below ``threshold`` x its peak and has
    been so for at least ``margin`` s (the closure excitation itself is left out). The prediction
    coefficients (order ``order``, default 2 (n_formants + 1)) minimise the squared prediction error
    summed over all closed samples in [start, end] s; poles wider than ``max_bandwidth`` are dropped.
    Raises :class:`InputError` when the glottis hardly closes (fewer than 8 x order closed samples).
    """
    x = np.asarray(audio, dtype=float).reshape(-1)
    g = np.asarray(glottal_flow, dtype=float).reshape(-1)
    if x.size == 0 or g.shape != x.shape or not (np.all(np.isfinite(x)) and np.all(np.isfinite(g))):
        raise InputError("audio and glottal_flow must be finite arrays of the same length", "glottal_flow")
    if not 0 < threshold < 1 or margin < 0 or delay < 0:
        raise InputError("threshold must be in (0, 1), margin and delay >= 0", "closed phase")
    new_fs = 2.0 * max_formant
    ratio = Fraction(new_fs / fs).limit_denominator(1000)
    if ratio != 1:
        x = resample_poly(x, ratio.numerator, ratio.denominator)
        g = resample_poly(g, ratio.numerator, ratio.denominator)
    p = order or 2 * (n_formants + 1)
    d = int(round(delay * new_fs))
    g = np.concatenate([np.full(d, g[0]), g[: g.size - d]]) if d else g
    i0 = max(p, int(start * new_fs))
    i1 = x.size if end is None else min(x.size, int(end * new_fs))
    if i1 - i0 <= p:
        raise InputError("the analysis interval is too short", "start/end")
    peak = float(np.max(g[i0:i1]))
    closed = g < threshold * peak
    ok = closed.copy()
    for k in range(1, int(round(margin * new_fs)) + 1):
        ok[k:] &= closed[:-k]
        ok[:k] = False
    idx = np.nonzero(ok)[0]
    idx = idx[(idx >= i0) & (idx < i1)]
    if idx.size < 8 * p:
        raise InputError(f"only {idx.size} closed-phase samples (the glottis hardly closes)", "glottal_flow")
    hist = np.stack([x[idx - k] for k in range(1, p + 1)], axis=1)
    coef, *_ = np.linalg.lstsq(hist, -x[idx], rcond=None)
    fr, bw = lpc_poles_to_formants(np.concatenate([[1.0], coef]), new_fs, 50.0, max_formant - 50.0)
    if max_bandwidth is not None:
        fr = fr[bw <= max_bandwidth]
    out = np.full(n_formants, np.nan)
    out[: min(n_formants, fr.size)] = fr[:n_formants]
    return out


def spectrum(audio: np.ndarray, fs: float, *, start: float = 0.0, end: float | None = None,
             resolution: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """Long-term average spectrum of ``audio`` over [start, end] s: ``(freqs (F,) Hz, level (F,) dB)``,
    Welch's method with Hann windows of 1/resolution s, normalised so the maximum is 0 dB."""
    x = np.asarray(audio, dtype=float).reshape(-1)
    i0 = int(start * fs)
    i1 = x.size if end is None else int(end * fs)
    seg = x[i0:i1]
    if seg.size < 16:
        raise InputError("too few samples for a spectrum", "audio")
    nper = min(seg.size, int(fs / resolution))
    f, pxx = welch(seg, fs=fs, window="hann", nperseg=nper)
    db = 10 * np.log10(np.maximum(pxx, 1e-30))
    return f, db - db.max()


def lpc_envelope(audio: np.ndarray, fs: float, *, order: int | None = None, start: float = 0.0,
                 end: float | None = None, n_points: int = 1024) -> tuple[np.ndarray, np.ndarray]:
    """Burg LPC spectral envelope over [start, end]: ``(freqs (n_points,) Hz, level dB, max 0)``."""
    x = np.asarray(audio, dtype=float).reshape(-1)
    seg = x[int(start * fs): None if end is None else int(end * fs)]
    order = order or int(2 + fs / 1000)
    seg = np.concatenate([seg[:1], seg[1:] - 0.95 * seg[:-1]]) * np.hanning(seg.size)
    a = burg_lpc(seg, order)
    freqs = np.linspace(0, fs / 2, n_points)
    z = np.exp(-2j * np.pi * freqs / fs)
    h = 1.0 / np.abs(np.polyval(a[::-1], z))
    db = 20 * np.log10(np.maximum(h, 1e-30))
    return freqs, db - db.max()


def formant_table(rows: Mapping[str, Sequence[float]], columns: Sequence[str] = ("F1", "F2", "F3")) -> str:
    """A Markdown table like thesis Table 5.1: ``rows`` label -> formants (Hz)."""
    head = "| case | " + " | ".join(columns) + " |\n| --- |" + " --- |" * len(columns) + "\n"
    body = "".join(
        f"| {label} | " + " | ".join("n/a" if not np.isfinite(v) else f"{v:.0f}" for v in list(vals)[: len(columns)]) + " |\n"
        for label, vals in rows.items()
    )
    return head + body
