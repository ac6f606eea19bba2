"""One short cine phantom (3 frames) and one pipeline run on it, shared by the pipeline's tests and the
inverse-from-images tests (which reuse the run's tracking folder)."""

from __future__ import annotations

from pathlib import Path

import pytest

N_FRAMES = 3


@pytest.fixture(scope="session")
def cine_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from workbench.imaging.phantom.cine import simulate_cine
    from workbench.imaging.phantom.cine_writer import write_cine

    out = tmp_path_factory.mktemp("pipeline") / "cine"
    write_cine(out, seed=3, truth=simulate_cine(n_frames=N_FRAMES))
    return out


@pytest.fixture(scope="session")
def run(cine_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    from workbench.pipeline.run import PipelineOptions, run_pipeline

    out = tmp_path_factory.mktemp("pipeline_out") / "run"
    seen: list[float] = []
    res = run_pipeline(cine_dir, out, PipelineOptions(element_size=10.0, n_markers=16),
                       progress=lambda f, m: seen.append(f))
    assert seen == sorted(seen) and seen[-1] == pytest.approx(1.0)
    return out, res


