"""The automatic segmentation (no gestures) of the development pairs under an engine variant (JSON
overrides of the validated preset without a prior); prints Dice / MHD per pair and the means per set.

    python automatic_variants.py '{"prior_fallback": "template", "prior_blend": 0.5}' V1

The pairs' folders are those of development.json ("sets"), made under /tmp/seg.
"""

import json
import sys
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from workbench.segmentation.params import PRIOR_ONLY
from workbench.segmentation.protocol import run_one

variant = json.loads(sys.argv[1])
tag = sys.argv[2]
A = "/tmp/seg/dev0_hard"
H = "/tmp/seg/heldout1"
pairs = [(f"{A}/{s}", f"{A}/{t}", "tongue.ply") for s, t in
         (("F02", "F01"), ("F03", "F02"), ("F01", "F03"), ("M02", "M01"), ("M03", "M02"), ("M01", "M03"))]
pairs += [(f"{H}/sources/{s}", f"{H}/targets/{t}", "surface.ply") for t in ("H00", "H01", "H02") for s in ("F01", "M01")]
tasks = [{"source": {"id": s.split("/")[-1], "image": s + "/image.nii.gz", "surface": s + "/tongue.ply"},
          "target": {"id": t.split("/")[-1], "image": t + "/image.nii.gz", "labels": t + "/labels.nii.gz",
                     "surface": t + "/" + ts},
          "group": "A" if "dev0" in t else "B", "engine": {**PRIOR_ONLY, **variant}, "budget": 0, "curve": False,
          "prealign": "global", "cache_dir": "/tmp/seg/cache"} for s, t, ts in pairs]
rows = []
with ProcessPoolExecutor(2) as ex:
    for r in ex.map(run_one, tasks):
        rows.append(r)
        print(f"{tag} {r['group']} {r['source']}->{r['target']} {r['before_dice']:.1f} {r['before_mhd']:.2f}", flush=True)
for g in "AB":
    d = [r["before_dice"] for r in rows if r["group"] == g]
    m = [r["before_mhd"] for r in rows if r["group"] == g]
    print(f"{tag} {g}: dice {np.mean(d):.1f} (min {np.min(d):.1f}) mhd {np.mean(m):.2f}")
with open(f"/tmp/seg/pipe_{tag}.json", "w") as fh:
    json.dump(rows, fh, default=str)
