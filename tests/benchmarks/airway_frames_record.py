"""Per-frame F1-F3 of the image and truth airways before/after (npz files of airway_frames_run.py, in the
current folder), into a JSON record. Usage: python tests/benchmarks/airway_frames_record.py OUT.json"""
import json
import sys

import numpy as np


def length(line: np.ndarray) -> float:
    """Length (mm) of a polyline (k, 3) mm."""
    return float(np.linalg.norm(np.diff(line, axis=0), axis=1).sum())


runs = {"dev_seed0": {"before": "base0.npz", "after": "dev0c.npz"},
        "report_seed5": {"before": "rep5_before.npz", "after": "rep5_after.npz"}}
out = {"format": "workbench-airway-formants", "target_pct": 5.0}
for name, pair in runs.items():
    out[name] = {}
    for when, f in pair.items():
        d = np.load(f)
        ks = sorted({int(k.split("_")[0]) for k in d.files})
        rows, errs = [], []
        for k in ks:
            fi, ft = d[f"{k}_fi"], d[f"{k}_ft"]
            e = 100 * (fi - ft) / ft
            errs.append(e)
            rows.append({"frame": k, "image_hz": np.round(fi, 1).tolist(), "truth_hz": np.round(ft, 1).tolist(),
                         "error_pct": np.round(e, 2).tolist(),
                         "length_mm": {"image": round(length(d[f"{k}_li"]), 2), "truth": round(length(d[f"{k}_lt"]), 2)}})
        a = np.abs(np.array(errs))
        out[name][when] = {"frames": rows, "summary": {
            "mean_abs_error_pct": np.round(a.mean(0), 2).tolist(), "max_abs_error_pct": np.round(a.max(0), 2).tolist(),
            "frames_within_target": int(np.all(a <= 5.0, axis=1).sum()), "n_frames": len(ks)}}
json.dump(out, open(sys.argv[1], "w"), indent=1)
for n in runs:
    for w in ("before", "after"):
        print(n, w, out[n][w]["summary"])
