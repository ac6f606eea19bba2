"""The threaded engine loop: commands through futures, pause/step, errors, stop."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from workbench.errors import CommandError
from workbench.segmentation import EngineParams, SegmentationModel, SourceModel
from workbench.segmentation.loop import EngineLoop
from workbench.segmentation.synthetic import blob_pair


@pytest.fixture(scope="module")
def pair():
    return blob_pair(1)


def _model(pair):
    src, tgt = pair
    p = EngineParams(clusters=30, radius_mm=4.0, profile_length=16, search_range=3)
    return SegmentationModel(SourceModel(src.image, src.vertices, src.faces), tgt.image, p)


def test_loop_runs_applies_commands_and_stops(pair):
    model = _model(pair)
    seen: list[int] = []
    got = threading.Event()

    def on_update(v: np.ndarray, it: int) -> None:
        assert v.shape == (642, 3)
        seen.append(it)
        if it >= 5:
            got.set()

    loop = EngineLoop(model, on_update=on_update, max_rate_hz=200)
    loop.start()
    assert loop.running
    assert got.wait(10)
    sid = loop.submit("add_spring", point=(1.0, 2.0, 0.0)).result(10)
    assert sid == 1
    bad = loop.submit("add_spring", point=(1e4, 0.0, 0.0))
    with pytest.raises(CommandError, match="outside"):
        bad.result(10)
    loop.pause()
    it0 = loop.call(lambda m: m.iteration).result(10)
    it1 = loop.step_once().result(10)
    assert it1 == it0 + 1
    assert loop.call(lambda m: m.iteration).result(10) == it1  # paused: no further iterations
    loop.stop()
    assert not loop.alive
    assert seen == sorted(seen) and seen[0] == 1
    names = [c.name for c in model.commands]
    assert names == ["add_spring"]  # the failed command was not recorded
    assert model.commands[0].iteration > 0
