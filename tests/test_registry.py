"""Plugin registry: discovery through entry points, protocol checks, broken plugins skipped."""

from __future__ import annotations

import sys
import textwrap
from importlib.metadata import EntryPoint
from pathlib import Path

import pytest

from workbench.errors import PluginError
from workbench.registry import EXTENSION_POINTS, Registry


def _make_module(tmp_path: Path, name: str, body: str) -> None:
    (tmp_path / f"{name}.py").write_text(textwrap.dedent(body))


@pytest.fixture
def fake_plugins(tmp_path, monkeypatch):
    _make_module(
        tmp_path,
        "wb_good_plugin",
        """
        class Reader:
            name = "fake"
            suffixes = (".fake",)
            def can_read(self, path):
                return str(path).endswith(".fake")
            def read(self, path, **options):
                return "volume-from-" + str(path)
        READER = Reader()
        """,
    )
    _make_module(tmp_path, "wb_broken_plugin", "raise RuntimeError('boom at import')\n")
    _make_module(tmp_path, "wb_wrong_plugin", "class X:\n    name = 'x'\nOBJ = X()\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    for m in ("wb_good_plugin", "wb_broken_plugin", "wb_wrong_plugin"):
        sys.modules.pop(m, None)
    eps = {
        "workbench.volume_readers": [
            EntryPoint("fake", "wb_good_plugin:READER", "workbench.volume_readers"),
            EntryPoint("broken", "wb_broken_plugin:READER", "workbench.volume_readers"),
            EntryPoint("wrong", "wb_wrong_plugin:OBJ", "workbench.volume_readers"),
        ]
    }
    return Registry(lambda group: eps.get(group, []))


def test_good_plugin_is_found_and_broken_ones_are_reported(fake_plugins):
    reg = fake_plugins
    readers = reg.plugins("volume_readers")
    assert list(readers) == ["fake"]
    assert readers["fake"].read("a.fake") == "volume-from-a.fake"
    broken = {b.name: b for b in reg.broken("volume_readers")}
    assert set(broken) == {"broken", "wrong"}
    assert "boom at import" in broken["broken"].error
    assert "does not implement VolumeReader" in broken["wrong"].error
    assert "can_read" in broken["wrong"].error


def test_get_names_alternatives_and_broken_reason(fake_plugins):
    with pytest.raises(PluginError, match="available: fake"):
        fake_plugins.get("volume_readers", "nope")
    with pytest.raises(PluginError, match="installed but broken"):
        fake_plugins.get("volume_readers", "broken")


def test_unknown_point_rejected(fake_plugins):
    with pytest.raises(PluginError, match="unknown extension point"):
        fake_plugins.plugins("teleporters")


def test_runtime_registration_checks_protocol(fake_plugins):
    with pytest.raises(PluginError, match="does not implement"):
        fake_plugins.register("similarity_measures", "bad", object())

    class Sim:
        name = "const"

        def score(self, reference, windows):
            return windows.sum(-1)

    fake_plugins.register("similarity_measures", "const", Sim())
    assert "const" in fake_plugins.plugins("similarity_measures")


def test_builtin_plugins_register_through_entry_points():
    """Every extension point has at least one built-in plugin installed via pyproject entry points."""
    reg = Registry()
    for point in EXTENSION_POINTS:
        found = reg.plugins(point)
        assert found, f"no built-in plugin for {point}: {[b.error for b in reg.broken(point)]}"
    assert not reg.broken(), [f"{b.point}/{b.name}: {b.error}" for b in reg.broken()]


def test_cli_lists_plugins(capsys):
    from workbench.cli import main

    assert main(["plugins"]) == 0
    out = capsys.readouterr().out
    assert "volume_readers" in out and "nifti" in out
