"""Replay the oracle's gestures from cached post-automatic states, with variant params / caps; trace each gesture."""
import argparse
import json
import pickle
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, "/work/main")
from workbench.imaging.io import read_volume
from workbench.segmentation import metrics as M
from workbench.segmentation.oracle import Oracle, run_oracle

ap = argparse.ArgumentParser()
ap.add_argument("pattern", nargs="+")
ap.add_argument("--params", default="{}")
ap.add_argument("--cap", type=int, default=40)
ap.add_argument("--trace", action="store_true")
ap.add_argument("--budget", type=int, default=10)
ap.add_argument("--json", default=None)
a = ap.parse_args()
files = sorted(f for pat in a.pattern for f in Path("/tmp/gx/data").glob(pat + ".pkl"))
rows = []
for f in files:
    d = pickle.load(open(f, "rb"))
    model, task = d["model"], d["task"]
    o0 = d["oracle"]
    labels = read_volume(task["target"]["labels"])
    tv, tf = o0.truth_vertices, o0.truth_faces
    def measure(model=model, labels=labels, tv=tv, tf=tf):
        x = model.vertices
        lab = M.rasterize(x, model.faces, labels)
        ab, ba = M.surface_distances(x, tv, model.faces, tf)
        return 100.0 * M.dice(lab, labels), float(max(ab.mean(), ba.mean()))
    b = measure()
    pv = json.loads(a.params)
    if pv:
        model.params = model.params.updated(**pv)
    oracle = Oracle(tv, tf, o0.image, budget=a.budget)
    t0 = time.perf_counter()
    c0 = time.process_time()
    it0 = model.iteration
    if not a.trace:
        run_oracle(model, oracle, a.cap)
    else:
        while True:
            c = oracle.next_drag(model.vertices)
            if c is None:
                break
            x0 = model.vertices
            err0, _ = oracle.errors(x0)
            move = np.asarray(c.point) - np.asarray(c.start)
            gid = model.add_drag(c.start, c.point)
            dh = model.drags[-1]
            patch = dh.weights > 0
            wide = np.linalg.norm(x0 - x0[dh.vertex], axis=1) < 25
            line = []
            done = 0
            recent = []
            for k in range(1, a.cap + 1):
                before = model._x
                model.step(1)
                recent.append(float(np.linalg.norm(model._x - before, axis=1).mean()))
                if k in (1, 3, 10, 20, 40, 80, 160) or k == a.cap:
                    x = model.vertices
                    e, _ = oracle.errors(x)
                    line.append(f"it{k}: press {np.linalg.norm(x[dh.vertex]-c.point):.1f} patch {e[patch].mean():.2f} wide25 {e[wide].mean():.2f} all {e.mean():.2f}")
                if len(recent) >= 5 and max(recent[-5:]) < model.params.tolerance_mm:
                    break
            x1 = model.vertices
            e1, _ = oracle.errors(x1)
            moved = np.linalg.norm(x1 - x0, axis=1)
            dist = np.linalg.norm(x0 - x0[dh.vertex], axis=1)
            print(f"  g{len(oracle.clicks)} |move| {np.linalg.norm(move):.1f} err@press {c.error_mm:.1f} patch n={patch.sum()} "
                  f"moved>0.5: {(moved>0.5).sum()} moved>0.5 beyond 15mm: {(moved[dist>15]>0.5).sum()} max beyond15 {moved[dist>15].max():.1f}; "
                  f"patch err {err0[patch].mean():.2f}->{e1[patch].mean():.2f}, wide {err0[wide].mean():.2f}->{e1[wide].mean():.2f}, "
                  f"all {err0.mean():.2f}->{e1.mean():.2f} iters {k}")
            print("     " + " | ".join(line))
    af = measure()
    dt = time.perf_counter() - t0
    cpu = time.process_time() - c0
    n_it = model.iteration - it0
    print(f"{f.stem}: before {b[0]:.1f} % {b[1]:.2f} mm -> after {af[0]:.1f} % {af[1]:.2f} mm; {len(oracle.clicks)} gestures, {n_it} its, {dt:.1f}s wall {cpu:.1f}s cpu", flush=True)
    rows.append({"pair": f.stem, "before_dice": b[0], "before_mhd": b[1], "after_dice": af[0], "after_mhd": af[1], "iterations": n_it, "seconds": dt, "cpu_seconds": cpu, "gestures": len(oracle.clicks)})
for g in ("heldout", "hard"):
    r = [x for x in rows if x["pair"].startswith(g)]
    if r:
        print(f"{g}: n={len(r)} before {np.mean([x['before_dice'] for x in r]):.2f} % {np.mean([x['before_mhd'] for x in r]):.2f} mm; after {np.mean([x['after_dice'] for x in r]):.2f} % {np.mean([x['after_mhd'] for x in r]):.2f} mm; its/gesture {np.sum([x['iterations'] for x in r])/max(1,np.sum([x['gestures'] for x in r])):.1f} s/gesture {np.sum([x['seconds'] for x in r])/max(1,np.sum([x['gestures'] for x in r])):.2f}")
if a.json:
    Path(a.json).write_text(json.dumps({"params": json.loads(a.params), "cap": a.cap, "rows": rows}, indent=1))
