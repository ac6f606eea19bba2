"""Protocol bookkeeping: plan, summary statistics, sweep table, figures and resume journal."""

from __future__ import annotations

import json

import numpy as np
import pytest

from workbench.errors import InputError
from workbench.segmentation import protocol as P


def _fake_cohort(tmp_path, n=3):
    subjects = []
    for g, prefix in (("male", "M"), ("female", "F")):
        for i in range(1, n + 1):
            sid = f"{prefix}{i:02d}"
            (tmp_path / sid).mkdir()
            for name in ("image.nii.gz", "labels.nii.gz", "tongue.ply", "subject.json"):
                (tmp_path / sid / name).write_text("x")
            subjects.append({"id": sid, "group": g, "image": f"{sid}/image.nii.gz", "labels": f"{sid}/labels.nii.gz",
                             "surface": f"{sid}/tongue.ply", "description": f"{sid}/subject.json"})
    (tmp_path / "cohort.json").write_text(json.dumps({"format": "workbench.cohort", "version": 1, "seed": 0,
                                                      "subjects": subjects}))
    return tmp_path


def test_plan_pairs_every_member_with_every_other_within_groups(tmp_path):
    tasks = P.plan(_fake_cohort(tmp_path), sweep=True, sweep_pairs=2)
    main = [t for t in tasks if t["tag"] == "main"]
    assert len(main) == 2 * 3 * 2  # (3 x 2) ordered pairs per group
    assert all(t["source"]["id"] != t["target"]["id"] and t["source"]["id"][0] == t["target"]["id"][0] for t in main)
    assert {t["group"] for t in main[:2]} == {"male", "female"}  # interleaved
    sweep = [t for t in tasks if t["tag"].startswith("sweep:")]
    assert len(sweep) == sum(len(v) for v in P.SWEEPS.values()) * 2
    assert all(t["budget"] == 0 for t in sweep)
    # each run's shape prior (default scope "cohort"): every other subject of both groups, never the target
    # (nor the source: it joins by itself); the template's size from the group's other members
    everyone = {f"{g}{i:02d}" for g in "MF" for i in (1, 2, 3)}
    for t in main + sweep:
        pair = {t["source"]["id"], t["target"]["id"]}
        assert {p.split("/")[-2] for p in t["training"]} == everyone - pair
        group = {f"{t['target']['id'][0]}{i:02d}" for i in (1, 2, 3)} - pair
        assert {p.split("/")[-2] for p in t["size_training"]} == group
        assert set(t["size_training"]) <= set(t["training"])
    # the appearance model's images are the same subjects' images
    for t in main:
        assert [p.split("/")[-2] for p in t["training_images"]] == [p.split("/")[-2] for p in t["training"]]
        assert all(p.endswith("image.nii.gz") for p in t["training_images"])
    # scope "group": the group's other members only, every one of them sizing the template
    for t in P.plan(tmp_path, sweep=False, prior_scope="group"):
        ids = {p.split("/")[-2] for p in t["training"]}
        assert ids == {f"{t['target']['id'][0]}{i:02d}" for i in (1, 2, 3)} - {t["source"]["id"], t["target"]["id"]}
        assert "size_training" not in t
    with pytest.raises(InputError, match="prior scope"):
        P.plan(tmp_path, sweep=False, prior_scope="everyone")
    assert all(not t["training"] and not t["training_images"] for t in P.plan(tmp_path, sweep=False, prior=False))
    assert P.task_key(main[0]) != P.task_key({**main[0], "training": []})
    assert P.task_key(main[0]) != P.task_key({**main[0], "training_images": []})
    assert P.task_key(main[0]) != P.task_key({**main[0], "size_training": main[0]["training"]})


def test_resume_keys_change_with_the_oracle_only_for_runs_that_click(tmp_path, monkeypatch):
    import workbench.segmentation.oracle as O

    tasks = P.plan(_fake_cohort(tmp_path), sweep=True, sweep_pairs=2)
    main = next(t for t in tasks if t["tag"] == "main")
    sweep = next(t for t in tasks if t["tag"].startswith("sweep:"))
    before = P.task_key(main), P.task_key(sweep)
    assert P.task_key({**main, "iterations_per_click": 10}) != before[0]
    monkeypatch.setattr(O, "ORACLE_VERSION", O.ORACLE_VERSION + 1)
    assert P.task_key(main) != before[0]  # a new oracle reruns the clicking runs ...
    assert P.task_key(sweep) == before[1]  # ... but not the automatic-only sweep


def test_resume_keys_change_with_the_protocol_settings(tmp_path, monkeypatch):
    tasks = P.plan(_fake_cohort(tmp_path), sweep=True, sweep_pairs=2)
    main = next(t for t in tasks if t["tag"] == "main")
    sweep = next(t for t in tasks if t["tag"].startswith("sweep:"))
    before = P.task_key(main), P.task_key(sweep)
    # a changed protocol setting reruns every run it acts on: no stale results under a new configuration
    monkeypatch.setitem(P.PROTOCOL_ENGINE, "alpha_e", P.PROTOCOL_ENGINE["alpha_e"] + 0.1)
    assert P.task_key(main) != before[0] and P.task_key(sweep) != before[1]
    monkeypatch.undo()
    assert (P.task_key(main), P.task_key(sweep)) == before
    # a spring setting acts only where the oracle clicks
    monkeypatch.setitem(P.PROTOCOL_ENGINE, "spring_hysteresis_mm", 2.5)
    assert P.task_key(main) != before[0] and P.task_key(sweep) == before[1]


def _result(group, before, after, tag="main", **extra):
    return {"tag": tag, "group": group, "source": "a", "target": "b", "initial_dice": 50.0, "initial_mhd": 5.0,
            "before_dice": before, "before_mhd": 3.0 - before / 100, "before_hd95": 5.0, "before_msd": 1.0,
            "after_dice": after, "after_mhd": 2.0, "after_hd95": 4.0, "after_msd": 1.0, "clicks": 10,
            "auto_seconds": 2.0, "total_seconds": 3.0, "curve_dice": [before, after], "curve_mhd": [3.0, 2.0],
            "iterations": 100, "init_iterations": 20, "deform_iterations": 80, **extra}


def test_summary_means_and_sample_sds_and_figures(tmp_path):
    rs = [_result("male", 80.0, 85.0), _result("male", 84.0, 89.0), _result("female", 90.0, 91.0),
          _result("male", 0, 0, tag="sweep:clusters", param_clusters=300),
          _result("male", 70.0, 0, tag="sweep:clusters", param_clusters=1)]
    rs[3]["before_dice"] = 88.0
    s = {r["group"]: r for r in P.summarise(rs)}
    assert s["male"]["runs"] == 2 and np.isclose(s["male"]["before_dice_mean"], 82.0)
    assert np.isclose(s["male"]["before_dice_sd"], np.std([80.0, 84.0], ddof=1))
    assert np.isclose(s["all"]["after_dice_mean"], (85 + 89 + 91) / 3)
    sw = P.sweep_summary(rs)
    assert [(r["value"], r["dice_mean"]) for r in sw] == [(1, 70.0), (300, 88.0)]
    figs = P.plot_results(rs, tmp_path)
    assert {p.name for p in figs} == {"dice_mhd_by_group.png", "sensitivity.png"}
    assert all(p.stat().st_size < 300_000 for p in figs)


def test_journal_resumes_without_rerunning(tmp_path, monkeypatch):
    calls = []

    def fake_run(task):
        calls.append(task["target"]["id"])
        return _result(task["group"], 80.0, 85.0)

    monkeypatch.setattr(P, "_safe_run", fake_run)
    tasks = [t for t in P.plan(_fake_cohort(tmp_path), sweep=False)]
    journal = tmp_path / "runs.jsonl"
    P.execute(tasks[:5], workers=1, progress=None, journal=journal)
    assert len(calls) == 5
    out = P.execute(tasks, workers=1, progress=None, journal=journal)
    assert len(calls) == len(tasks) and len(out) == len(tasks)
    rep = P.report(tmp_path)
    assert rep["runs"] == len(tasks) and (tmp_path / "summary.csv").is_file()


def test_protocol_params_carry_the_protocol_settings_with_or_without_a_prior():
    from workbench.segmentation.params import EngineParams

    with_prior = P.protocol_params()
    for name, value in P.PROTOCOL_ENGINE.items():
        assert getattr(with_prior, name) == value, name
    bare = P.protocol_params(prior=False)
    assert bare.appearance == "source" and bare.template == "source" and bare.prior_fallback == "template"
    # everything else as with the prior, and different from the engine's (thesis) defaults
    assert bare.updated(appearance=with_prior.appearance, template=with_prior.template) == with_prior
    assert bare.clusters != EngineParams().clusters and bare.profile_length != EngineParams().profile_length


# --- the honest split's bookkeeping ---------------------------------------------------------------------------------
def test_standard_error_is_over_targets_not_runs():
    """Four runs on two targets: the runs of a target are averaged first (hand-computed)."""
    runs = [{"target": "A", "d": 80.0}, {"target": "A", "d": 84.0}, {"target": "B", "d": 90.0},
            {"target": "B", "d": 90.0}]
    se, n = P.target_standard_error(runs, "d")
    # per-target means 82 and 90: SD = sqrt(32), SE = SD / sqrt(2) = 4
    assert n == 2 and se == pytest.approx(4.0)
    assert np.isnan(P.target_standard_error(runs[:2], "d")[0])
    rows = [{"tag": "main", "group": "g", "source": s, "target": t, "before_dice": d, "before_mhd": 1.0,
             "after_dice": d, "after_mhd": 1.0, "before_hd95": 2.0, "after_hd95": 2.0, "clicks": 0,
             "auto_seconds": 1.0} for (s, t), d in zip([("B", "A"), ("C", "A"), ("A", "B"), ("C", "B")],
                                                       [80.0, 84.0, 90.0, 90.0])]
    row = P.summarise(rows)[-1]
    assert row["targets"] == 2 and row["before_dice_se"] == pytest.approx(4.0)
    # over runs the SE would have been SD(80, 84, 90, 90) / 2, which is not what the table holds
    assert row["before_dice_se"] != pytest.approx(np.std([80, 84, 90, 90], ddof=1) / 2)


def test_frozen_settings_hash_follows_every_setting(monkeypatch):
    a = P.frozen_settings()
    h = P.settings_sha256(a)
    assert h == P.settings_sha256(json.loads(json.dumps(a)))  # canonical: key order does not matter
    assert P.settings_sha256(P.frozen_settings("translation")) != P.settings_sha256(P.frozen_settings("rigid"))
    monkeypatch.setitem(P.PROTOCOL_ENGINE, "clusters", P.PROTOCOL_ENGINE["clusters"] + 1)
    assert P.settings_sha256(P.frozen_settings()) != h
    monkeypatch.setitem(P.PROTOCOL_ITERATIONS, "deform_iterations", 1)
    assert a["iterations"]["deform_iterations"] != 1


def test_pair_subset_covers_every_target_first_and_atlas_rows_follow(tmp_path):
    tasks = P.plan(_fake_cohort(tmp_path), sweep=False, pairs_per_group=3, atlas=True, prealign="global")
    main = [t for t in tasks if t["tag"] == "main"]
    atlas = [t for t in tasks if t["tag"] == "atlas"]
    assert len(main) == 6 and len(atlas) == 6
    for g in ("male", "female"):
        rs = [t for t in main if t["group"] == g]
        assert len({t["target"]["id"] for t in rs}) == 3  # 3 pairs of a group: 3 different targets
        assert all(t["source"]["id"] != t["target"]["id"] for t in rs)
    assert all(t["prealign"] == "global" for t in main)
    assert [(t["source"]["id"], t["target"]["id"]) for t in atlas] == [(t["source"]["id"], t["target"]["id"])
                                                                        for t in main]
    keys = {P.task_key(t) for t in tasks}
    assert len(keys) == len(tasks)
    assert P.task_key(main[0]) != P.task_key({**main[0], "prealign": "similarity"})


#: the regression pair's Dice (%) at 2 mm must stay above this (measured 77.4 % when it was set)
REGRESSION_DICE_FLOOR = 72.0


def test_regression_pair_at_2mm_keeps_its_dice(tmp_path):
    """One small pair of the hard cohort (no shared frame; 2 mm voxels; no prior), the automatic
    segmentation with the protocol's settings and the global start: its Dice against the target's true
    label must not drop below the floor, and the automatic stage must beat doing nothing by far."""
    from workbench.imaging.phantom import write_cohort

    out = write_cohort(tmp_path / "c", 4, seed=0, workers=1, spacing=2.0, hard=True)
    tasks = P.plan(out, sweep=False, budget=0, prior=False, prealign="global", pairs_per_group=1, curve=False)
    task = next(t for t in tasks if t["group"] == "female")
    assert (task["source"]["id"], task["target"]["id"]) == ("F02", "F01")
    r = P.run_one(task)
    assert r["initial_dice"] < 20.0
    assert r["before_dice"] >= REGRESSION_DICE_FLOOR, r["before_dice"]
    assert r["before_mhd"] < 4.0, r["before_mhd"]
