"""The Load tab: what is loaded now, a cohort example, the target image and the source model from paths
or uploads. Each load says in the tab what it is doing, and why it was refused."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import viser

from workbench.app import loading
from workbench.app.panels.base import PanelActions
from workbench.errors import WorkbenchError

if TYPE_CHECKING:
    from workbench.app.view import WorkbenchApp

#: prior_blend set when a model is built with a cohort shape prior (see :meth:`LoadPanel.load_example`)
PRIOR_BLEND_DEFAULT = 0.5


def cohort_prior_params() -> Any:
    """EngineParams of a model built with a cohort shape prior: the evaluation protocol's settings
    (``PROTOCOL_ENGINE``: the region measure, 150 clusters, L = 20, the appearance model, springs that move
    a 20 mm patch and keep their vertex within 1 mm), the ones the README's before/after-click figures
    were measured with."""
    from workbench.segmentation.protocol import protocol_params

    return protocol_params().updated(prior_blend=PRIOR_BLEND_DEFAULT, appearance="model")


class LoadPanel(PanelActions):
    """The Load tab of a :class:`~workbench.app.view.WorkbenchApp`."""

    ACTION = "load panel action"

    def __init__(self, app: WorkbenchApp) -> None:
        self.app = app
        self.last_error: str | None = None
        self.examples = app.examples
        self._pending_source_image: Path | None = None

    def build(self, gui: viser.GuiApi) -> LoadPanel:
        self.loaded_text = gui.add_markdown("**Loaded:** nothing yet.")
        self.message = gui.add_markdown("")
        ids = [e.id for e in self.examples] or ["(no cohort)"]
        have = bool(self.examples)
        gui.add_markdown("**Example from the cohort**" if have else
                         "**Example from the cohort**: none (no cohort folder was given to this app)")
        # without a cohort the example inputs are hidden: they would name no subject that is loaded
        self.example_target = gui.add_dropdown("Target subject", tuple(ids), initial_value=ids[-1], visible=have)
        self.example_source = gui.add_dropdown("Source model", tuple(ids), initial_value=ids[0], visible=have)
        self.example_prior = gui.add_checkbox(
            "Shape prior from the other subjects", initial_value=have, visible=have,
            hint="Statistics of the other cohort subjects' expert surfaces (never the target's) fill in where "
                 "the image shows no boundary; built once per source (about 2 s per subject), then cached.",
        )
        self.load_example_button = gui.add_button("Load example", visible=have)
        self.load_example_button.on_click(self._action(
            lambda: self.load_example(self.example_target.value, self.example_source.value,
                                      prior=bool(self.example_prior.value)),
            "loading the example and building the model"))
        gui.add_markdown("**Target image**")
        self.target_path = gui.add_text("Path", initial_value="",
                                        hint="A NIfTI or NRRD file, or a folder of one DICOM series.")
        self.load_path_button = gui.add_button("Load target from path")
        self.load_path_button.on_click(self._action(lambda: self.load_target_path(self.target_path.value),
                                                    "reading the image"))
        self.upload_target = gui.add_upload_button("Upload target (NIfTI, NRRD, DICOM zip)")
        self.upload_target.on_upload(self._action(
            lambda: self.load_target_upload(self.upload_target.value.name, self.upload_target.value.content),
            "reading the uploaded image"))
        gui.add_markdown("**Target from thick-slice stacks**")
        self.stack_paths = gui.add_text(
            "Stacks", initial_value="",
            hint="Two or three stacks of thick slices of one scan (e.g. sagittal, coronal, axial), their paths "
                 "separated by commas: rebuilt into one isotropic volume (iterative back-projection, each stack "
                 "rigidly corrected onto the others).")
        self.reconstruct_button = gui.add_button("Reconstruct and load target")
        self.reconstruct_button.on_click(self._action(lambda: self.load_target_stacks(self.stack_paths.value),
                                                      "rebuilding one volume from the stacks"))
        gui.add_markdown("**Source model** (image + surface)")
        self.source_image_path = gui.add_text("Source image", initial_value="")
        self.source_surface_path = gui.add_text("Source surface", initial_value="",
                                                hint="The tongue's surface on the source image: STL, PLY or OBJ.")
        self.load_source_button = gui.add_button("Load source from paths")
        self.load_source_button.on_click(self._action(
            lambda: self.load_source_paths(self.source_image_path.value, self.source_surface_path.value),
            "reading and remeshing the source model"))
        self.upload_source_image = gui.add_upload_button("Upload source image")
        self.upload_source_surface = gui.add_upload_button("Upload source surface (STL, PLY, OBJ)")
        self.upload_source_image.on_upload(self._action(
            lambda: self._source_image_uploaded(self.upload_source_image.value.name,
                                                self.upload_source_image.value.content),
            "reading the uploaded source image"))
        self.upload_source_surface.on_upload(self._action(
            lambda: self._source_surface_uploaded(self.upload_source_surface.value.name,
                                                  self.upload_source_surface.value.content),
            "reading and remeshing the uploaded source surface"))
        return self

    def _action(self, fn: Callable[[], Any], busy: str) -> Callable[[viser.GuiEvent[Any]], None]:
        def cb(ev: viser.GuiEvent[Any]) -> None:
            self._guard(fn, ev.client, busy=busy)

        return cb

    # --- what is loaded ----------------------------------------------------------------------------
    def refresh(self) -> None:
        """The top of the tab and the example dropdowns show what is loaded now."""
        st = self.app.state
        self.app.set_if_changed(self.loaded_text, "content", self.loaded_summary())
        for handle, name in ((self.example_target, st.target_name), (self.example_source, st.source_name)):
            if name and name in handle.options and handle.value != name:
                self.app.set_quiet(handle, name)

    def loaded_summary(self) -> str:
        """What is loaded now (markdown)."""
        st = self.app.state
        if st.target is None and st.source is None:
            return "**Loaded:** nothing yet."
        lines = ["**Loaded**"]
        if st.target is not None:
            sp = " x ".join(f"{s:g}" for s in np.asarray(st.target.spacing))
            truth = " with ground truth" if st.truth is not None else ""
            lines.append(f"Target: {st.target_name or 'image'}, {st.target.shape} voxels of {sp} mm{truth}")
        else:
            lines.append("Target: none")
        if st.source is not None:
            n = int(np.asarray(st.source.vertices).shape[0])
            prior = ", with a shape prior" if getattr(st.source, "prior", None) is not None else ""
            lines.append(f"Source model: {st.source_name or 'model'}, {n} vertices{prior}")
        else:
            lines.append("Source model: none")
        lines.append("Segmentation model: " + ("built" if st.model is not None else "not built"))
        return "  \n".join(lines)

    # --- loading -----------------------------------------------------------------------------------
    def _example(self, ident: str) -> loading.Example:
        for e in self.examples:
            if e.id == ident:
                return e
        raise WorkbenchError(f"no cohort subject {ident!r}")

    def load_example(self, target_id: str, source_id: str, build: bool = True, prior: bool = False) -> None:
        """Load a cohort subject as the target (with its ground truth) and another as the source.

        prior: give the source a statistical shape prior and an appearance model from the cohort's other
        subjects (never the target), the template sized by the source's group, as the evaluation protocol
        does, and build the model with :func:`cohort_prior_params`.
        """
        if target_id == source_id:
            raise WorkbenchError("choose a source model from another subject than the target")
        state = self.app.state
        t, s = self._example(target_id), self._example(source_id)
        volume, truth = loading.load_example_target(t)
        source = loading.source_from_example(s)
        shapes = 0
        if prior:
            from workbench.segmentation.appearance import profile_settings

            settings = profile_settings(cohort_prior_params(), float(np.min(volume.spacing)))
            shapes = loading.attach_cohort_prior(source, self.examples, {t.id, s.id}, self.app.work_dir / "priors",
                                                 settings, size_group=s.group)
        state.set_target(volume, name=t.id, truth=truth, origin={"path": str(t.image)})
        state.set_source(source, name=s.id)
        if build:
            state.build_model(cohort_prior_params() if shapes else None)
        if prior:
            self._notify(None, "Shape prior", f"{shapes} shapes of the cohort (target left out), sized as the "
                         f"{s.group} group" if shapes else "no other subjects in the cohort: no prior")

    def load_target_path(self, path: str) -> None:
        """Load the target image from a file or DICOM folder (sessions refer to that path)."""
        if not str(path).strip():
            raise WorkbenchError("type the path of the target image first")
        p = Path(path).expanduser()
        volume = loading.read_volume_path(p)
        self.app.state.set_target(volume, name=p.name, origin={"path": str(p.resolve())})
        self._maybe_build()

    def load_target_stacks(self, paths: str, iterations: int = 5) -> None:
        """Rebuild one isotropic target from thick-slice stacks (``paths``: comma-separated files or DICOM
        folders; :func:`workbench.imaging.reconstruct.reconstruct_stacks`), keep it as NIfTI in the work
        folder for sessions, and load it. Progress is shown in the tab."""
        from workbench.imaging.reconstruct import reconstruct_stacks

        parts = [q.strip() for q in str(paths).replace(";", ",").split(",") if q.strip()]
        if len(parts) < 2:
            raise WorkbenchError("give the paths of at least two stacks, separated by commas")
        stacks = [loading.read_volume_path(Path(q).expanduser()) for q in parts]
        rec = reconstruct_stacks(stacks, iterations=iterations,
                                 progress=lambda what, f: self.say(f"Rebuilding the target: {what} ({100 * f:.0f} %)"))
        kept = loading.keep_volume(rec.volume, self.app.work_dir / "uploads", "target-reconstructed")
        name = f"{len(stacks)} stacks rebuilt"
        self.app.state.set_target(rec.volume, name=name, origin={"path": str(kept)})
        moved = max(c["translation_mm"] for c in rec.correction_summary())
        self.say(f"Target rebuilt from {len(stacks)} stacks: {rec.volume.shape} voxels of "
                 f"{float(np.min(rec.volume.spacing)):.3g} mm (largest stack correction {moved:.2f} mm).")
        self._maybe_build()

    def load_target_upload(self, name: str, content: bytes) -> None:
        """Load an uploaded target; a NIfTI copy is kept in the work folder for sessions."""
        volume = loading.volume_from_upload(name, content)
        kept = loading.keep_volume(volume, self.app.work_dir / "uploads", "target-" + name)
        self.app.state.set_target(volume, name=name, origin={"path": str(kept)})
        self._maybe_build()

    def load_source_paths(self, image: str, surface: str) -> None:
        """Load the source model from an image path and a surface path."""
        if not str(image).strip() or not str(surface).strip():
            raise WorkbenchError("type the paths of both the source image and its surface first")
        self.app.state.set_source(loading.source_from_paths(image, surface), name=Path(image).name)
        self._maybe_build()

    def _source_image_uploaded(self, name: str, content: bytes) -> None:
        volume = loading.volume_from_upload(name, content)
        self._pending_source_image = loading.keep_volume(volume, self.app.work_dir / "uploads", "source-" + name)
        self.say(f"Source image {name} read: now upload the source surface.")

    def _source_surface_uploaded(self, name: str, content: bytes) -> None:
        if self._pending_source_image is None:
            raise WorkbenchError("upload the source image before its surface")
        v, f = loading.surface_from_upload(name, content)
        kept = loading.keep_surface(v, f, self.app.work_dir / "uploads", "source-" + name)
        self.app.state.set_source(loading.source_from_paths(self._pending_source_image, kept), name=name)
        self._maybe_build()

    def _maybe_build(self) -> None:
        state = self.app.state
        if state.target is not None and state.source is not None:
            state.build_model()
