"""The pipeline's report: one HTML page (figures embedded as PNG, audio as WAV) and a text summary.

Sections: the targets against what was reached, the stage times, what the solution shares with the truth,
then per stage its figures against the truth: segmentation (frame-0 Dice / MHD, Dice and MHD per
propagated frame), the displacement field's error per frame, the activations (estimated against the
truth), the formant tracks (image airway against the truth airway) and the audio of both. Figures need
matplotlib; without it the page has the tables only.
"""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path
from typing import Any

import numpy as np


def _has_matplotlib() -> bool:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def _png(fig: Any) -> str:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _img(uri: str | None, alt: str) -> str:
    return f'<p><img src="{uri}" alt="{html.escape(alt)}" style="max-width:100%"></p>' if uri else ""


def _table(header: list[str], rows: list[list[Any]]) -> str:
    def cell(x: Any) -> str:
        if isinstance(x, bool):
            return "yes" if x else "<b>no</b>"
        if isinstance(x, float):
            return f"{x:.3g}" if abs(x) < 1e-2 and x != 0 else f"{x:.2f}"
        return html.escape(str(x))

    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{cell(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _segmentation_figure(results: dict[str, Any]) -> str | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = results["segmentation"]["frames"]
    f = [r["frame"] for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3))
    ax[0].plot(f, [r["dice"] for r in rows], "o-")
    ax[0].axhline(90, color="grey", ls="--", lw=1)
    ax[0].set(xlabel="frame", ylabel="Dice %", title="tongue Dice vs truth labels")
    ax[1].plot(f, [r["mhd"] for r in rows], "o-", color="tab:orange")
    ax[1].set(xlabel="frame", ylabel="MHD mm", title="tongue MHD vs truth surface")
    fig.tight_layout()
    return _png(fig)


def _field_figure(results: dict[str, Any]) -> str | None:
    import matplotlib.pyplot as plt

    rows = results["field"]["frames"]
    f = [r["frame"] for r in rows]
    fig, ax = plt.subplots(figsize=(6, 3))
    ax.plot(f, [r["field_mean"] for r in rows], "o-", label="error mean")
    ax.plot(f, [r["field_p95"] for r in rows], "s-", label="error p95")
    ax.plot(f, [r["motion_mean"] for r in rows], "k--", label="true motion mean")
    ax.axhline(1.0, color="grey", ls=":", lw=1)
    ax.set(xlabel="frame", ylabel="mm", title="displacement field error inside the truth tongue")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _png(fig)


def _activation_figure(inv: Any) -> str | None:
    from workbench.pipeline.inverse import plot_activations_vs_truth

    buf = io.BytesIO()
    plot_activations_vs_truth(inv, buf)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _formant_figure(results: dict[str, Any], airways: tuple[list[Any], list[Any]] | None) -> str | None:
    import matplotlib.pyplot as plt

    ac = results["acoustics"]
    rows = ac["frames"]
    t = [r["time_s"] for r in rows]
    fi = np.array([r["image_hz"] for r in rows])
    ft = np.array([r["truth_hz"] for r in rows])
    ncol = 2 if airways is not None else 1
    fig, axes = plt.subplots(1, ncol, figsize=(5 * ncol + 1, 3.4), squeeze=False)
    ax = axes[0, 0]
    for j, c in enumerate(("tab:blue", "tab:orange", "tab:green")):
        ax.plot(t, ft[:, j], "--", color=c, label=f"F{j + 1} truth airway")
        ax.plot(t, fi[:, j], "o-", ms=3, color=c, label=f"F{j + 1} image airway")
    ax.set(xlabel="time (s)", ylabel="Hz", title="formant tracks")
    ax.legend(fontsize=7, ncol=2)
    if airways is not None:
        img, tru = airways
        ax = axes[0, 1]
        for k, c in ((0, "tab:blue"), (len(img) // 2, "tab:orange"), (len(img) - 1, "tab:green")):
            ax.plot(tru[k].stations, tru[k].areas / 100, "--", color=c, label=f"frame {k} truth")
            ax.plot(img[k].stations, img[k].areas / 100, "-", color=c, label=f"frame {k} image")
        ax.set(xlabel="distance from the glottis end (mm)", ylabel="area (cm²)", title="area functions")
        ax.legend(fontsize=7)
    fig.tight_layout()
    return _png(fig)


def _audio(path: Path, label: str) -> str:
    if not path.is_file():
        return f"<p>{html.escape(label)}: not synthesized</p>"
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return (f'<p>{html.escape(label)} ({path.name}): <audio controls src="data:audio/wav;base64,{data}">'
            "</audio></p>")


def target_rows(results: dict[str, Any]) -> list[list[Any]]:
    return [[t["figure"], t["target"], float(t["reached"]), bool(t["met"])] for t in results["targets"]]


def format_summary(results: dict[str, Any]) -> str:
    """The targets table and the stage times as text."""
    lines = [f"{'figure':<44} {'target':<26} {'reached':>9}  met"]
    for fig, target, reached, met in target_rows(results):
        lines.append(f"{fig:<44} {target:<26} {reached:>9.3f}  {'yes' if met else 'NO'}")
    inv = results["inverse"]
    lines.append(f"inverse: tracking {inv['tracking_mm']['mean']:.2f} +- {inv['tracking_mm']['sd']:.2f} mm vs the "
                 f"estimated targets, {inv['tracking_vs_truth_mm']['mean']:.2f} mm vs the true paths "
                 f"(targets themselves {inv['target_error_mm']:.2f} mm off); RMSE driven exciters "
                 f"{inv['pattern_rmse']:.3f}")
    lines.append("stage times: " + ", ".join(f"{k} {v:.0f} s" for k, v in results["seconds"].items()))
    return "\n".join(lines)


def write_report(dest: Path, results: dict[str, Any], inv: Any, airways: tuple[list[Any], list[Any]] | None) -> Path:
    """Writes ``dest/report.html`` from the results (and the inverse report / airways for the figures)."""
    figs = _has_matplotlib()
    if figs:
        import matplotlib

        matplotlib.use("Agg")
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>workbench pipeline report</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto;line-height:1.4}"
        "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #bbb;padding:2px 8px;"
        "text-align:right}th{background:#eee}td:first-child{text-align:left}</style></head><body>",
        "<h1>From images to sound: one cine subject end to end</h1>",
        f"<p>cine folder <code>{html.escape(results['cine'])}</code>, {results['n_frames']} frames; command "
        f"<code>{html.escape(results.get('command') or '')}</code></p>",
        "<h2>Targets (issue #28)</h2>",
        _table(["figure", "target", "reached", "met"], target_rows(results)),
        "<h2>Stage times</h2>",
        _table(["stage", "seconds"], [[k, float(v)] for k, v in results["seconds"].items()]),
        "<h2>What the solution shares with the truth</h2><ul>"
        + "".join(f"<li>{html.escape(s)}</li>" for s in results["shared_with_truth"]) + "</ul>",
        "<p>Not shared:</p><ul>" + "".join(f"<li>{html.escape(s)}</li>" for s in results["not_shared"]) + "</ul>",
    ]
    seg = results["segmentation"]
    parts += ["<h2>1. Segmentation and propagation (tongue)</h2>",
              _table(["structure", "frame-0 Dice %", "frame-0 MHD mm"],
                     [[k, float(v["dice"]), float(v["mhd"])] for k, v in seg["structures"].items()])]
    if figs:
        parts.append(_img(_segmentation_figure(results), "Dice and MHD per frame"))
    parts.append(_table(["frame", "t s", "gestures", "Dice %", "MHD mm"],
                        [[r["frame"], float(r["time_s"]), r["gestures"], float(r["dice"]), float(r["mhd"])]
                         for r in seg["frames"]]))
    parts.append("<h2>2. Displacement fields</h2>")
    if figs:
        parts.append(_img(_field_figure(results), "field error per frame"))
    parts.append(_table(["frame", "error mean mm", "error p95 mm", "true motion mean mm"],
                        [[r["frame"], float(r["field_mean"]), float(r["field_p95"]), float(r["motion_mean"])]
                         for r in results["field"]["frames"]]))
    iv = results["inverse"]
    parts += ["<h2>3. Inverse: activations from the images</h2>",
              f"<p>subject model {int(iv['model']['elements'])} elements, {int(iv['model']['nodes'])} nodes; "
              f"{iv['n_markers']} markers inside the tongue; {iv['n_steps']} steps, {iv['flagged_steps']} flagged.</p>",
              _table(["figure", "value"], [
                  ["activation RMSE, all estimated exciters", float(iv["activation_rmse"])],
                  ["activation RMSE, exciters the truth drives", float(iv["pattern_rmse"])],
                  ["tracking error vs the estimated targets, mm (mean of per-marker means)", float(iv["tracking_mm"]["mean"])],
                  ["tracking error vs the true marker paths, mm", float(iv["tracking_vs_truth_mm"]["mean"])],
                  ["estimated targets vs the true paths, mm", float(iv["target_error_mm"])]]),
              _table(["exciter", "RMSE", "estimated peak", "true peak"],
                     [[c, float(v), float(iv["estimated_peaks"][c]), float(iv["true_peaks"].get(c, 0.0))]
                      for c, v in iv["per_control_rmse"].items()])]
    if figs:
        parts.append(_img(_activation_figure(inv), "activations estimated vs truth"))
    ac = results.get("acoustics")
    if ac is not None:
        sm = ac["summary"]
        parts += ["<h2>4. Acoustics: image airway against the truth airway</h2>",
                  f"<p>airway Dice (image tract vs truth tract) mean {sm['airway_dice_mean']:.1f} %, min "
                  f"{sm['airway_dice_min']:.1f} %; mean |error| F1 {sm['mean_abs_error_pct'][0]:.1f} %, "
                  f"F2 {sm['mean_abs_error_pct'][1]:.1f} %, F3 {sm['mean_abs_error_pct'][2]:.1f} %; "
                  f"{sm['frames_within_target']} of {len(ac['frames'])} frames within 5 % on all three.</p>"]
        if figs:
            parts.append(_img(_formant_figure(results, airways), "formant tracks and area functions"))
        parts.append(_table(["frame", "t s", "F1 img", "F2 img", "F3 img", "F1 truth", "F2 truth", "F3 truth",
                             "err F1 %", "err F2 %", "err F3 %", "airway Dice %"],
                            [[r["frame"], float(r["time_s"]), *map(float, r["image_hz"]), *map(float, r["truth_hz"]),
                              *map(float, r["error_pct"]), float(r["airway_dice"])] for r in ac["frames"]]))
        parts += [_audio(dest / "audio_image.wav", "utterance from the image airways"),
                  _audio(dest / "audio_truth.wav", "utterance from the truth airways")]
    parts.append("<p>Machine-readable figures: <code>results.json</code>.</p></body></html>")
    out = dest / "report.html"
    out.write_text("\n".join(parts), encoding="utf-8")
    return out
