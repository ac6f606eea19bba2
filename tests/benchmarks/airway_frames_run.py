"""The airway stage alone on a cine folder: per-frame F1-F3 of the image and the truth airway, saved to an npz.

Usage: python tests/benchmarks/airway_frames_run.py CINE_DIR OUT.npz [FRAMES, e.g. 0,11,16]"""
import sys
import time

import numpy as np

from workbench.pipeline import airway_frames as af
from workbench.tracking.cinedata import CineFolder

cine_dir, out = sys.argv[1], sys.argv[2]
frames = [int(x) for x in sys.argv[3].split(",")] if len(sys.argv) > 3 and sys.argv[3] else None
cine = CineFolder.open(cine_dir)
g = cine.index["labels_grid"]
aff = np.asarray(g["affine"], float)
shape = tuple(int(s) for s in g["shape"])
frames = frames if frames is not None else list(range(cine.n_frames))
rec = {}
for k in frames:
    t0 = time.time()
    a = af.image_airway(cine.stack(k), aff, shape)
    b = af.truth_airway(cine.labels(k))
    e = af.formant_errors(a.formants, b.formants)
    print(f"{k:2d} img {np.round(a.formants).astype(int)} tru {np.round(b.formants).astype(int)} "
          f"err {np.round(e,1)} L {a.length_mm:.1f}/{b.length_mm:.1f} "
          f"g {np.round(a.line[0],1)}/{np.round(b.line[0],1)} l {np.round(a.line[-1],1)}/{np.round(b.line[-1],1)} {time.time()-t0:.0f}s", flush=True)
    rec[k] = dict(fi=a.formants, ft=b.formants, si=a.stations, ai=a.areas, st=b.stations, at=b.areas,
                  li=a.line, lt=b.line)
np.savez(out, **{f"{k}_{n}": v for k, d in rec.items() for n, v in d.items()})
E = np.array([af.formant_errors(rec[k]["fi"], rec[k]["ft"]) for k in frames])
A = np.abs(E)
print("mean", np.round(A.mean(0), 2), "worst", np.round(A.max(0), 2), "within5", int(np.all(A <= 5, 1).sum()), "/", len(frames))
