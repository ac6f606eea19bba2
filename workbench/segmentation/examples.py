"""Example session files (replayed by the tests): ``python -m workbench.segmentation.examples DIR``.

One session on a small synthetic blob pair, and one on two coarse subjects of the synthetic phantom
cohort (generated from their seeds, so the session stays a few kilobytes).
"""

from __future__ import annotations

import sys
from pathlib import Path

from workbench.segmentation.engine import SegmentationModel
from workbench.segmentation.params import EngineParams
from workbench.segmentation.source import SourceModel
from workbench.segmentation.synthetic import blob_inputs, blob_pair

PHANTOM_SPACING = 2.5


def _interact(m: SegmentationModel) -> None:
    m.set_mode("init")
    m.converge(max_iterations=40)
    m.set_mode("deform")
    m.converge(max_iterations=40)
    a = m.add_spring(tuple(m.vertices[7] * 1.04))
    m.run(10)
    b = m.add_spring(tuple(m.vertices[300] * 0.97))
    m.step(6)  # live iterations (no command), as in the browser
    m.undo()
    m.redo()
    m.remove_spring(a)
    m.set_params(alpha_i=0.8)
    m.converge(max_iterations=30)
    m.remove_spring(b)
    m.step(5)


def blob_session(path: Path) -> None:
    src, tgt = blob_pair(0)
    p = EngineParams(clusters=40, radius_mm=4.0, profile_length=20, search_range=3)
    m = SegmentationModel(SourceModel(src.image, src.vertices, src.faces, origin=blob_inputs(0)), tgt.image, p)
    _interact(m)
    m.save_session(path)


def phantom_session(path: Path, source: tuple[str, str, int] = ("M02", "male", 2),
                    target: tuple[str, str, int] = ("M01", "male", 1)) -> None:
    from workbench.imaging.phantom import generate_subject

    def gen(sid: str, group: str, seed: int, attribute: str | None) -> dict[str, object]:
        return {"generator": {"name": "phantom_subject", "attribute": attribute,
                              "kwargs": {"subject_id": sid, "group": group, "seed": seed, "spacing": PHANTOM_SPACING}}}

    s = generate_subject(*source, spacing=PHANTOM_SPACING)
    t = generate_subject(*target, spacing=PHANTOM_SPACING)
    origin = {"source_image": gen(*source, "image"), "source_surface": gen(*source, None),
              "target": gen(*target, "image")}
    src = SourceModel(s.image, s.tongue_vertices, s.tongue_faces, n_vertices=642, origin=origin)
    p = EngineParams(clusters=60, radius_mm=8.0, profile_length=16, search_range=3)
    m = SegmentationModel(src, t.image, p, inputs=origin)
    _interact(m)
    m.save_session(path)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    out = Path(args[0] if args else "sessions")
    out.mkdir(parents=True, exist_ok=True)
    blob_session(out / "blob_small.json")
    phantom_session(out / "phantom_M02_to_M01.json")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
