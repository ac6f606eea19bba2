"""``workbench demo acoustics``: synthesize /a/, /i/ and /u/, write WAVs and a spectrum figure.

Writes ``vowel_a.wav``, ``vowel_i.wav``, ``vowel_u.wav``, ``vowels_spectra.png`` and
``formants.md`` (a table like thesis Table 5.1) to ``--out`` (default ``acoustics_demo``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def run_demo(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from workbench.acoustics.chain import C_SOUND, lossy_resonances, transfer_function
    from workbench.acoustics.formants import (
        closed_phase_formants,
        formant_table,
        lpc_envelope,
        measure_formants,
        spectrum,
    )
    from workbench.acoustics.timedomain import simulate, write_wav
    from workbench.acoustics.vowels import PETERSON_BARNEY_MALE, vowel_area_function
    from workbench.acoustics.walls import DEFAULT_WALLS

    out = Path(getattr(args, "out", None) or "acoustics_demo")
    out.mkdir(parents=True, exist_ok=True)
    duration = 0.6
    fig, axes = plt.subplots(3, 2, figsize=(10, 8.5), gridspec_kw={"width_ratios": [1, 2.2]})
    rows: dict[str, list[float]] = {}
    for r, vowel in enumerate("aiu"):
        af = vowel_area_function(vowel)
        res = simulate(af, duration)
        write_wav(out / f"vowel_{vowel}.wav", res.audio, res.fs)
        fm = measure_formants(res.audio, res.fs, start=0.5 * duration)
        cp = closed_phase_formants(res.audio, res.fs, res.glottal_flow, delay=af.length / C_SOUND,
                                   start=0.5 * duration)
        tf_peaks = lossy_resonances(af, 4, walls=DEFAULT_WALLS)  # the walls of the synthesis
        pb = PETERSON_BARNEY_MALE[vowel]
        rows[f"/{vowel}/ synthesized audio (Burg)"] = list(fm[:3])
        rows[f"/{vowel}/ synthesized audio, closed phases (covariance LPC)"] = list(cp[:3])
        rows[f"/{vowel}/ transfer function peaks"] = list(tf_peaks[:3])
        rows[f"/{vowel}/ Peterson & Barney 1952"] = list(pb)
        ax = axes[r, 0]
        e = af.edges * 100
        ax.step(np.concatenate([e[:-1], [e[-1]]]), np.concatenate([af.areas, [af.areas[-1]]]) * 1e4, where="post", color="k")
        ax.set_ylabel("area (cm$^2$)")
        ax.set_title(f"/{vowel}/ area function (glottis at 0)", fontsize=10)
        if r == 2:
            ax.set_xlabel("distance from glottis (cm)")
        ax = axes[r, 1]
        f, db = spectrum(res.audio, res.fs, start=0.5 * duration)
        sel = f <= 5000
        ax.plot(f[sel], db[sel], color="0.6", lw=0.8, label="audio spectrum")
        fe, de = lpc_envelope(res.audio, res.fs, start=0.5 * duration)
        sel = fe <= 5000
        ax.plot(fe[sel], de[sel], color="C0", lw=1.5, label="LPC envelope")
        ft = np.linspace(20, 5000, 1000)
        h = np.abs(transfer_function(af, ft, walls=DEFAULT_WALLS)) * ft  # radiated ~ frequency x volume velocity
        ax.plot(ft, 20 * np.log10(h / h.max()) - 5, "C2--", lw=1, label="transfer function (chain matrix)")
        for k, x in enumerate(fm[:4]):
            ax.axvline(x, color="C3", lw=1, ls=":")
            ax.text(x, 3, f"F{k + 1} {x:.0f}", color="C3", fontsize=8, ha="center")
        ax.plot(pb, [-62] * 3, "kv", ms=6, label="Peterson & Barney F1-F3")
        ax.set_ylim(-70, 10)
        ax.set_xlim(0, 5000)
        ax.set_ylabel("level (dB)")
        ax.set_title(f"/{vowel}/ synthesized, f0 {res.f0:.0f} Hz", fontsize=10)
        if r == 0:
            ax.legend(fontsize=7, loc="upper right", ncol=2)
        if r == 2:
            ax.set_xlabel("frequency (Hz)")
        print(f"/{vowel}/: f0 {res.f0:.0f} Hz, formants of the audio " + ", ".join(f"{x:.0f}" for x in fm)
              + " Hz; closed phases " + ", ".join(f"{x:.0f}" for x in cp)
              + " Hz; transfer-function peaks " + ", ".join(f"{x:.0f}" for x in tf_peaks)
              + f" Hz; Peterson & Barney {pb[0]:.0f}/{pb[1]:.0f}/{pb[2]:.0f}")
    fig.tight_layout()
    fig.savefig(out / "vowels_spectra.png", dpi=80)
    plt.close(fig)
    (out / "formants.md").write_text(formant_table(rows), encoding="utf-8")
    print(f"wrote {out}/vowel_[aiu].wav, {out}/vowels_spectra.png, {out}/formants.md")
    return 0
