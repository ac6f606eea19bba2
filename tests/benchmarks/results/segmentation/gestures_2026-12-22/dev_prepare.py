"""Cache post-automatic models of dev pairs via protocol.run_one (oracle patched to pickle the state)."""
import pickle
import sys
import time
from pathlib import Path

sys.path.insert(0, "/work/main")
import workbench.segmentation.oracle as O
from workbench.imaging.phantom import load_cohort, write_cohort
from workbench.segmentation.params import PRIOR_ONLY
from workbench.segmentation.protocol import plan, run_one

out = Path("/tmp/gx/data")
out.mkdir(parents=True, exist_ok=True)
which = sys.argv[1]
tasks = []
if which == "heldout":
    from tests.benchmarks.heldout_segmentation import _target
    src_dir = out / "sources"
    if not (src_dir / "cohort.json").is_file():
        write_cohort(src_dir, 2, seed=0, workers=1)
    sources = [{"id": e.id, "image": str(e.image), "surface": str(e.surface)} for e in load_cohort(src_dir)]
    targets = [_target(s, out / "targets") for s in range(3)]
    tasks = [{"source": s, "target": t, "group": "heldout", "engine": dict(PRIOR_ONLY), "budget": 10,
              "curve": False, "prealign": "global", "cache_dir": str(out / "cache")} for t in targets for s in sources]
else:
    tasks = plan("/tmp/cohorts/dev0_hard", cache_dir=str(out / "cache_hard"), sweep=False, curve=False, pairs_per_group=3)
real = O.run_oracle
for t in tasks:
    key = f"{which}_{t['source']['id']}_{t['target']['id']}"
    f = out / f"{key}.pkl"
    if f.exists():
        continue
    def patched(model, oracle, iterations_per_click=40, after_click=None, _f=f, _t=t):
        with open(_f, "wb") as fh:
            pickle.dump({"model": model, "oracle": oracle, "task": _t}, fh)
        return []
    O.run_oracle = patched
    t0 = time.perf_counter()
    r = run_one(t)
    print(key, f"before {r['before_dice']:.1f} {r['before_mhd']:.2f} auto {r['auto_seconds']:.0f}s", flush=True)
