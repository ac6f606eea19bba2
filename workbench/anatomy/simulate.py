"""Forward simulation of a tongue-jaw-hyoid model: activate bundles, segments or jaw muscles, constant or
over time, solve to equilibrium or integrate, and export the motion.

Activations are given per control name (any exciter of the model: ``GGP``, ``GGP_L``, ``GGa_L``, ``STYp``,
``AT``, ``AT_L``, ``jaw_openers``, ...), each a constant in [0, 1] or a time series ``(times (k,) s, values
(k,))`` interpolated linearly. Text form (CLI): ``NAME=0.1`` or ``NAME=t0:a0,t1:a1,...``.

Modes
-----
* ``"static"``: equilibrium at the final activations (Newton with load steps). With ``bones="coupled"``
  the mandible and hyoid have no elastic support at rest, so equilibrium is reached by damped dynamics
  instead: integrate with the activations held until the largest node speed falls below
  ``settle_speed`` (default 1 mm/s) or for at most max(duration, 1 s); ``info["settled"]`` tells which.
* ``"dynamic"``: linearised backward Euler over ``duration`` s with step ``h`` (the FE core's step).

Results: :class:`SimulationResult` (times, node positions, body transforms, landmark tracks, activations),
written as NPZ (everything) or CSV (landmark tracks and the mid-sagittal contour).
"""

from __future__ import annotations

import csv
import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from workbench.anatomy.build import FEHandles, build_fe
from workbench.anatomy.model import TongueJawModel
from workbench.errors import InputError
from workbench.types import FloatArray, StrPath

log = logging.getLogger(__name__)

ActivationSpec = float | tuple[np.ndarray, np.ndarray]


def parse_activation(text: str) -> tuple[str, ActivationSpec]:
    """``"GGP=0.1"`` -> ("GGP", 0.1); ``"AT=0:0,0.2:0.05"`` -> ("AT", (times, values))."""
    if "=" not in text:
        raise InputError(f"expected NAME=VALUE or NAME=t:a,t:a, got {text!r}", "--activate")
    name, _, val = text.partition("=")
    name = name.strip()
    if not name:
        raise InputError(f"no name in {text!r}", "--activate")
    try:
        if ":" in val:
            pairs = [p.split(":") for p in val.split(",") if p.strip()]
            ts = np.array([float(a) for a, _ in pairs])
            vs = np.array([float(b) for _, b in pairs])
            spec: ActivationSpec = (ts, vs)
        else:
            spec = float(val)
    except ValueError:
        raise InputError(f"cannot read the value of {text!r}", "--activate") from None
    check_spec(name, spec)
    return name, spec


def check_spec(name: str, spec: ActivationSpec) -> None:
    """Raise InputError if an activation spec is out of range or malformed."""
    if isinstance(spec, tuple):
        ts, vs = (np.asarray(a, dtype=np.float64) for a in spec)
        if ts.ndim != 1 or ts.shape != vs.shape or len(ts) < 1:
            raise InputError("a time series is (times (k,), values (k,))", name)
        if np.any(np.diff(ts) <= 0):
            raise InputError("times must increase", name)
        vals = vs
    else:
        vals = np.array([float(spec)])
    if not np.all(np.isfinite(vals)) or vals.min() < 0 or vals.max() > 1:
        raise InputError(f"activations must be in [0, 1], got {vals.tolist()}", name)


def value_at(spec: ActivationSpec, t: float) -> float:
    if isinstance(spec, tuple):
        return float(np.interp(t, np.asarray(spec[0], float), np.asarray(spec[1], float)))
    return float(spec)


def ramp(value: float, ramp_time: float) -> tuple[FloatArray, FloatArray]:
    """Linear ramp from 0 at t = 0 to ``value`` at ``ramp_time``, then held."""
    return np.array([0.0, ramp_time]), np.array([0.0, value])


@dataclass
class SimulationResult:
    """Recorded motion.

    Attributes
    ----------
    times: (T,) s. nodes: (T, n, 3) m. body_names: rigid bodies. body_R: (T, nb, 3, 3) and body_t: (T, nb, 3):
    rest-to-current transforms ``x = R x0 + t`` of each body. landmarks: name -> (T, 3) m.
    activations: control -> (T,). mode, bones, muscles: how it was run. wall_time: s. info: solver figures.
    """

    times: FloatArray
    nodes: FloatArray
    body_names: list[str]
    body_R: FloatArray
    body_t: FloatArray
    landmarks: dict[str, FloatArray]
    activations: dict[str, FloatArray]
    mode: str
    bones: str
    muscles: str
    wall_time: float
    contour_nodes: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    info: dict[str, Any] = field(default_factory=dict)

    def displacement(self, frame: int = -1) -> FloatArray:
        """(n, 3) node displacement of ``frame`` against the first frame, m."""
        return self.nodes[frame] - self.nodes[0]

    def save_npz(self, path: StrPath) -> Path:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, Any] = {
            "times": self.times, "nodes": self.nodes, "body_R": self.body_R, "body_t": self.body_t,
            "body_names": np.array(self.body_names, dtype=str), "contour_nodes": self.contour_nodes,
        }
        for k, v in self.landmarks.items():
            arrays[f"landmark_{k}"] = v
        for k, v in self.activations.items():
            arrays[f"activation_{k}"] = v
        np.savez(p, **arrays)
        return p

    def save_csv(self, path: StrPath) -> Path:
        """One row per recorded time: t, each activation, each landmark x y z (m), the contour nodes' y z."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        header = ["time_s", *(f"act_{k}" for k in self.activations)]
        for k in self.landmarks:
            header += [f"{k}_x_m", f"{k}_y_m", f"{k}_z_m"]
        for n in self.contour_nodes:
            header += [f"contour{n}_y_m", f"contour{n}_z_m"]
        with p.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(header)
            for i, t in enumerate(self.times):
                row = [f"{t:.6g}", *(f"{v[i]:.6g}" for v in self.activations.values())]
                for v in self.landmarks.values():
                    row += [f"{c:.9g}" for c in v[i]]
                for n in self.contour_nodes:
                    row += [f"{self.nodes[i, n, 1]:.9g}", f"{self.nodes[i, n, 2]:.9g}"]
                w.writerow(row)
        return p


def damped_step(fe: Any, handles: FEHandles, h: float, controls: Mapping[str, float]) -> None:
    """One linearised backward-Euler step of the FE model (``workbench.fem.step``: Rayleigh damping of the
    tissue and the bodies' damping implicit, then the joints: TMJ, bite)."""
    from workbench.fem import step

    step(fe, h, controls)


class Recorder:
    """Collects frames of an FE model run."""

    def __init__(self, fe: Any, handles: FEHandles, names: list[str]) -> None:
        self.fe, self.handles, self.names = fe, handles, names
        self.times: list[float] = []
        self.nodes: list[np.ndarray] = []
        self.R: list[np.ndarray] = []
        self.t: list[np.ndarray] = []
        self.lm: dict[str, list[np.ndarray]] = {k: [] for k in handles.landmark_refs}
        self.acts: dict[str, list[float]] = {k: [] for k in names}

    def record(self, controls: Mapping[str, float]) -> None:
        s = self.fe.state
        self.times.append(float(s.time))
        self.nodes.append(s.x.copy())
        Rs, ts = [], []
        for b in self.handles.body_names:
            R, t = self.handles.body_transform(self.fe, b)
            Rs.append(R)
            ts.append(t)
        self.R.append(np.array(Rs).reshape(-1, 3, 3))
        self.t.append(np.array(ts).reshape(-1, 3))
        for k, v in self.handles.landmark_positions(self.fe).items():
            self.lm[k].append(v)
        for k in self.names:
            self.acts[k].append(float(controls.get(k, 0.0)))

    def result(self, mode: str, wall: float, info: dict[str, Any]) -> SimulationResult:
        h = self.handles
        return SimulationResult(
            np.array(self.times), np.array(self.nodes), list(h.body_names), np.array(self.R), np.array(self.t),
            {k: np.array(v) for k, v in self.lm.items()}, {k: np.array(v) for k, v in self.acts.items()},
            mode, h.bones, h.muscles, wall, h.model.contour_nodes.copy(), info,
        )


def simulate(
    model: TongueJawModel,
    activations: Mapping[str, ActivationSpec],
    *,
    mode: str = "static",
    bones: str = "fixed",
    muscles: str = "fibres",
    duration: float = 0.5,
    h: float = 0.01,
    load_steps: int = 2,
    record_every: int = 1,
    settle_speed: float = 1e-3,
    built: tuple[Any, FEHandles] | None = None,
) -> SimulationResult:
    """Run a forward simulation; see the module docstring. ``built`` reuses an FE model from
    :func:`~workbench.anatomy.build.build_fe` (its state is advanced in place)."""
    from workbench.fem import static_solve

    if mode not in ("static", "dynamic"):
        raise InputError(f"must be 'static' or 'dynamic', got {mode!r}", "mode")
    if not (h > 0 and duration > 0):
        raise InputError("h and duration must be > 0", "duration")
    for k, spec in activations.items():
        check_spec(k, spec)
    fe, handles = built if built is not None else build_fe(model, bones=bones, muscles=muscles)
    known = set(fe.control_names) | set(fe.actuator_names)
    bad = [k for k in activations if k not in known]
    jaw = {m.name for m in model.jaw_muscles} | {m.group for m in model.jaw_muscles} | {"jaw_openers", "jaw_closers"}
    if bad and handles.bones == "fixed" and set(bad) <= jaw:
        raise InputError(f"{bad} are jaw muscles: simulate them with bones='coupled' (--bones coupled)", "activations")
    if bad:
        raise InputError(f"unknown control(s) {bad}; try one of: {', '.join(handles.controls[:40])} ...", "activations")
    names = list(activations)
    rec = Recorder(fe, handles, names)
    rec.record({k: value_at(s, 0.0) if mode == "dynamic" else 0.0 for k, s in activations.items()})
    t0 = time.perf_counter()
    info: dict[str, Any] = {}
    if mode == "static" and handles.bones == "fixed":
        final = {k: value_at(spec, np.inf) for k, spec in activations.items()}
        res = static_solve(fe, final, load_steps=load_steps)
        info.update(iterations=res.iterations, residual=res.residual, load_steps=res.load_steps)
        rec.record(final)
    else:
        settle = mode == "static"
        n_steps = int(round(duration / h))
        max_steps = n_steps if not settle else int(round(max(duration, 1.0) / h))
        done, speed = 0, 0.0
        while done < max_steps:
            t = fe.state.time + h
            ctl = {n: value_at(spec, np.inf if settle else t) for n, spec in activations.items()}
            damped_step(fe, handles, h, ctl)
            done += 1
            if done % record_every == 0 or done == max_steps:
                rec.record(ctl)
            speed = float(np.abs(fe.state.v).max())
            if settle and done > 5 and speed < settle_speed:
                rec.record(ctl)
                break
        info.update(steps=done, h=h, final_max_speed=speed)
        if settle:
            info["settled"] = speed < settle_speed
    wall = time.perf_counter() - t0
    return rec.result(mode, wall, info)
