"""The browser workbench (viser): a thin view over the headless segmentation engine and its commands.

- :mod:`workbench.app.state`: :class:`~workbench.app.state.WorkbenchState`, the headless state (target,
  ground truth, source model, engine and its loop thread, frames, clicks, sessions, exports, metrics).
- :mod:`workbench.app.view`: :class:`~workbench.app.view.WorkbenchApp`, the viser GUI and scene over a state,
  made of :mod:`workbench.app.panes` (the four-pane board), :mod:`workbench.app.camera` (the straight-on
  camera, the wheel as slice steps) and :mod:`workbench.app.picking` (gestures and their preview).
- :mod:`workbench.app.geometry`: slice placement, click rays, mesh cross-sections, camera poses.
- :mod:`workbench.app.slicing`, :mod:`workbench.app.loading`, :mod:`workbench.app.publisher`,
  :mod:`workbench.app.wsprobe` (raw websocket client for benchmarks);
- :mod:`workbench.app.panels`: one panel per tab: Load, Segment, View (``display``), Metrics, Session, then
  the Model (FE modelling, fibre editing), Acoustics and Runs tabs.
- Commands: ``workbench serve`` (:mod:`~workbench.app.cli`), ``workbench demo`` (:mod:`~workbench.app.demo`),
  ``workbench bench app`` (:mod:`~workbench.benchmarks.app`).
"""
