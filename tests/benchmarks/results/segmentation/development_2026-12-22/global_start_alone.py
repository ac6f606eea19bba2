"""Dice of the source surface after the global start alone, for pairs, under settings given as JSON.

    python global_start_alone.py '{"refine_margin_mm": 4.0}' SRC_DIR:TGT_DIR ...

Each folder holds image.nii.gz, labels.nii.gz (the target) and tongue.ply or surface.ply (the source).
"""

import glob
import json
import sys
import time

import numpy as np

from workbench.imaging.io import read_volume
from workbench.segmentation import globalstart as G
from workbench.segmentation import metrics as M
from workbench.segmentation.source import SourceModel

opts = json.loads(sys.argv[1])
res = []
for pair in sys.argv[2:]:
    sdir, tdir = pair.split(":")
    surface = (glob.glob(sdir + "/tongue.ply") + glob.glob(sdir + "/surface.ply"))[0]
    src = SourceModel.from_files(sdir + "/image.nii.gz", surface)
    tgt = read_volume(tdir + "/image.nii.gz")
    lab = read_volume(tdir + "/labels.nii.gz")
    t = time.time()
    g = G.global_start(src.image, src.vertices, src.faces, tgt, **opts)
    dt = time.time() - t
    x = src.vertices @ g.matrix[:3, :3].T + g.matrix[:3, 3]
    d = 100 * M.dice(M.rasterize(x, src.faces, lab), lab)
    res.append(d)
    print(f"{sdir.split('/')[-1]}->{tdir.split('/')[-1]} dice {d:.1f} ({dt:.0f} s)", flush=True)
print("mean", np.mean(res), "min", np.min(res))
