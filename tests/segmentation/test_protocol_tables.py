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
    assert bare.prior_blend == 0.0 and bare.appearance == "source" and bare.template == "source"
    # everything else as with the prior, and different from the engine's (thesis) defaults
    assert bare.updated(prior_blend=with_prior.prior_blend, appearance=with_prior.appearance,
                        template=with_prior.template) == with_prior
    assert bare.clusters != EngineParams().clusters and bare.profile_length != EngineParams().profile_length
