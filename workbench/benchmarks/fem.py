"""``workbench bench fem``: static equilibrium and implicit dynamics of a 946-node, 740-hex tongue mesh.

Uses the ArtiSynth generic tongue mesh read in place from ``--artisynth DIR`` (or ``$WORKBENCH_ARTISYNTH``) when given
(nodes in metres, ANSYS hex order = VTK order), otherwise a structured hex block of similar size.
The jaw and hyoid attachment nodes are fixed, gravity is off; one fan-shaped genioglossus-like continuum
bundle (fibres from the jaw attachment towards each element) is activated to 10 %.

With the ArtiSynth data it also times the cross-checked static cases of the imported tongue alone
(attachments fixed, Mooney-Rivlin C10 1037 Pa, C20 486 Pa, kappa 100 C10, quadratic bulk term, mean
dilatation) under gravity and under 20 g along the +x axis of ArtiSynth's frame (the model's -y, posterior,
in RAS), and the coupled tongue-jaw-hyoid model at h = 10 ms, each figure printed next to its target;
``--json PATH`` writes the figures; ``--only dynamics`` (or ``static``) runs one part.

Each dynamics case also prints where a step's time goes (``_Breakdown``): the element kernel, the rest
of the force model, the step matrix, the joints' rows, factorisations, solves and the state update,
in CPU and wall milliseconds per step (exclusive: a part's time excludes the parts it calls).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from workbench.benchdata import add_artisynth_argument, artisynth_dir, figures_dir
from workbench.fem.actuators import BlemkerFibre
from workbench.fem.linear import cholesky_backend
from workbench.fem.materials import MooneyRivlin
from workbench.fem.mesh import Mesh
from workbench.fem.model import FEModel
from workbench.fem.solvers import (
    forward_simulate,
    implicit_step,
    implicit_step_stats,
    static_solve,
    step,
    step_solver,
)
from workbench.fem.structured import structured_hex_mesh


def tongue_geometry(artisynth: str | os.PathLike[str] | None = None) -> Path | None:
    """The ArtiSynth tongue's geometry folder (``models/tongue3d/geometry``), or None without the data."""
    art = artisynth_dir(artisynth)
    geometry = None if art is None else art / "models" / "tongue3d" / "geometry"
    return geometry if geometry is not None and (geometry / "tongue.node").is_file() else None


def tongue_mesh(geometry: Path | None = None) -> tuple[Mesh, np.ndarray, str]:
    """(mesh in metres, fixed node indices, description): the ArtiSynth tongue from ``geometry``
    (``models/tongue3d/geometry``) when it holds it, else a structured hex block."""
    if geometry is not None and (geometry / "tongue.node").is_file() and (geometry / "tongue.elem").is_file():
        nodes = np.loadtxt(geometry / "tongue.node")
        elem = np.loadtxt(geometry / "tongue.elem", dtype=np.int64)
        order = np.argsort(nodes[:, 0])
        X = nodes[order, 1:4]
        index = {int(i): k for k, i in enumerate(nodes[order, 0])}
        conn = np.vectorize(index.__getitem__)(elem[:, :8])
        fixed: list[int] = []
        rows = np.argsort(order)  # row of the file -> row of the sorted node array
        for name in ("jawAttachments.txt", "hyoidAttachments.txt"):
            p = geometry / name
            if p.is_file():  # zero-based rows of tongue.node, as ArtiSynth reads them
                fixed += [int(rows[int(t)]) for t in p.read_text().split()]
        if not fixed:  # fall back to the lowest nodes
            fixed = [int(i) for i in np.flatnonzero(X[:, 2] < X[:, 2].min() + 0.005)]
        return Mesh(X, {"hex8": conn}), np.unique(fixed), f"ArtiSynth generic tongue ({geometry})"
    mesh = structured_hex_mesh((0.07, 0.06, 0.05), (11, 9, 7))
    return mesh, np.flatnonzero(mesh.nodes[:, 2] < 1e-9), "structured hex block 70 x 60 x 50 mm"


def build(mesh: Mesh, fixed: np.ndarray) -> FEModel:
    model = FEModel(mesh, MooneyRivlin(c10=1037.0, c20=486.0), density=1040.0, rayleigh=(40.0, 0.03))
    model.fix_nodes(fixed)
    conn = mesh.cells["hex8"]
    cent = mesh.nodes[conn].mean(axis=1)
    origin = mesh.nodes[fixed].mean(axis=0)
    # a genioglossus-like fan: the third of the elements nearest the midplane (y), from the jaw origin
    mid = np.median(cent[:, 1])
    order = np.argsort(np.abs(cent[:, 1] - mid))
    el = np.sort(order[: len(order) // 3])
    d = cent[el] - origin
    model.add_bundle("GG", el, d / np.linalg.norm(d, axis=1, keepdims=True), BlemkerFibre())
    return model


def cook_tip(n: int, formulation: str) -> float:
    """Cook's membrane (plane strain, nu = 0.499 neo-Hookean): top-corner vertical displacement, mm."""
    from workbench.fem.materials import NeoHookean

    m = structured_hex_mesh((1.0, 1.0, 1.0), (n, n, 1))
    xi, eta, z = m.nodes.T
    X = np.column_stack([48.0 * xi, 44.0 * xi + eta * (44.0 - 28.0 * xi), z])
    mesh = m.with_nodes(X)
    E, nu = 240.565, 0.499
    model = FEModel(mesh, NeoHookean(E / (2 * (1 + nu)), E / (3 * (1 - 2 * nu))), formulation=formulation)
    model.fix_nodes(np.arange(mesh.n_nodes), "z")
    model.fix_nodes(np.flatnonzero(xi < 1e-12), "xy")
    right = np.flatnonzero(xi > 1 - 1e-12)
    j = np.round(eta[right] * n).astype(int)
    model.nodal_forces[right, 1] = 6.25 * (16.0 / n) * np.where((j == 0) | (j == n), 0.5, 1.0) / 2.0
    static_solve(model, load_steps=4)
    corner = np.flatnonzero((xi > 1 - 1e-12) & (eta > 1 - 1e-12))
    return float((model.state.x[corner, 1] - X[corner, 1]).mean())


def make_figures(out: Path) -> list[Path]:
    """Cook's membrane convergence and the activated tongue (PNG files in ``out``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    paths = []
    ns = [4, 10, 15, 20, 25, 30]
    ref = [6.141, 6.746, 6.824, 6.859, 6.873, 6.891]
    md = [cook_tip(n, "mean_dilatation") for n in ns]
    disp = [cook_tip(n, "displacement") for n in ns]
    fig, ax = plt.subplots(figsize=(5.5, 3.6), dpi=100)
    ax.plot(ns, ref, "k--", label="reference F-bar Q1 (OpenGeoSys)")
    ax.plot(ns, md, "o-", label="workbench, mean dilatation")
    ax.plot(ns, disp, "s-", label="workbench, plain displacement (locks)")
    ax.set_xlabel("elements per side")
    ax.set_ylabel("top-corner displacement (mm)")
    ax.set_title("Cook's membrane, neo-Hookean, nu = 0.499")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    p = out / "cook_membrane.png"
    fig.savefig(p)
    plt.close(fig)
    paths.append(p)
    mesh, fixed, what = tongue_mesh()
    model = build(mesh, fixed)
    static_solve(model, {"GG": 0.1})
    d = np.linalg.norm(model.state.x - mesh.nodes, axis=1) * 1000
    fig, axs = plt.subplots(1, 2, figsize=(8, 3.6), dpi=100, sharex=True, sharey=True)
    for a, X, title in ((axs[0], mesh.nodes, "rest"), (axs[1], model.state.x, "10 % GG-like bundle")):
        sc = a.scatter(X[:, 0] * 1000, X[:, 2] * 1000, c=d, s=6, cmap="viridis", vmin=0, vmax=float(d.max()))
        a.scatter(mesh.nodes[fixed, 0] * 1000, mesh.nodes[fixed, 2] * 1000, s=8, c="red", marker="x")
        a.set_title(title)
        a.set_aspect("equal")
        a.set_xlabel("x (mm)")
    axs[0].set_ylabel("z (mm)")
    fig.colorbar(sc, ax=axs, label="displacement (mm)")
    fig.suptitle(f"{what}: static equilibrium (red x = fixed attachment nodes)", fontsize=9)
    p = out / "tongue_activation.png"
    fig.savefig(p)
    plt.close(fig)
    paths.append(p)
    return paths


def _artisynth_static(geometry: Path, repeats: int) -> dict[str, dict[str, object]]:
    from workbench.anatomy.artisynth import import_artisynth, to_ras
    from workbench.anatomy.build import build_fe

    tj = import_artisynth(geometry.parents[2])
    out: dict[str, dict[str, object]] = {}
    warm, _ = build_fe(tj, bones="fixed", material={"bulk_log": 0.0})
    static_solve(warm)  # loads the compiled kernels and starts their threads outside the timings
    # ArtiSynth's +x axis is the model's -y (posterior) in RAS: the cross-check's 20 g case
    along_x = tuple(float(c) for c in to_ras(np.array([20 * 9.81, 0.0, 0.0])))
    cases = {"gravity": ((0.0, 0.0, -9.81), 0.25, None, 4.758039),
             "20 g along ArtiSynth +x": (along_x, 2.0, 35, 86.231164)}
    for label, (g, t_goal, it_goal, u_ref) in cases.items():
        ts, cs, r, u = [], [], None, 0.0
        for _ in range(repeats):
            fe, _ = build_fe(tj, bones="fixed", material={"bulk_log": 0.0})
            fe.gravity = np.array(g)
            t0, c0 = time.perf_counter(), time.process_time()
            r = static_solve(fe)
            ts.append(time.perf_counter() - t0)
            cs.append(time.process_time() - c0)
            u = float(np.linalg.norm(fe.state.x - fe.mesh.nodes, axis=1).max())
        assert r is not None
        t = statistics.median(ts)
        goal = f"goal <= {t_goal} s" + (f"; {r.iterations} Newton iterations [goal <= {it_goal}]" if it_goal else "")
        rel = abs(1000 * u - u_ref) / u_ref
        print(f"tongue alone (ArtiSynth import, attachments fixed), {label}: median {t:.3f} s wall, "
              f"{statistics.median(cs):.3f} s CPU over {repeats} runs [{goal}]; {r.iterations} Newton iterations, "
              f"{r.kept_tangents} on a kept tangent, {r.factorizations} factorisations, {r.trials} trial steps, "
              f"{r.cg_iterations} CG iterations; "
              f"max |u| {1000 * u:.6f} mm against the cross-check's {u_ref} mm: relative difference {rel:.1e} "
              "[goal <= 1e-6]")
        out[label] = {"gravity_m_s2": list(g), "median_s": t, "times_s": ts, "median_cpu_s": statistics.median(cs),
                      "iterations": r.iterations, "kept_tangents": r.kept_tangents,
                      "factorizations": r.factorizations, "trials": r.trials,
                      "cg_iterations": r.cg_iterations, "max_displacement_mm": 1000 * u,
                      "reference_mm": u_ref, "relative_difference": rel, "goal_s": t_goal,
                      "goal_iterations": it_goal or 0}
    return out


class _Breakdown:
    """Exclusive CPU and wall time of the parts of a step, by wrapping the functions that do them.

    ``with _Breakdown() as b: ...`` wraps them for the block (and restores them after); ``b.parts``
    maps a label to [CPU s, wall s, calls]. A part's time excludes the time of wrapped calls inside it.
    """

    PARTS = (
        ("workbench.fem.assembly", "Assembler", "evaluate", "element forces and tangents (compiled kernel, CSR scatter)"),
        ("workbench.fem.model", "FEModel", "evaluate", "rest of the force model (reduction, muscles, bodies)"),
        ("workbench.fem.solvers", None, "_step_matrix", "step matrix"),
        ("workbench.fem.solvers", None, "_constraint_rows", "joint rows"),
        ("workbench.fem.solvers", None, "factorize", "factorisation (sparse Cholesky, else SuperLU)"),
        ("workbench.fem.solvers", None, "solve_constrained", "solves (CG on the kept factors, joints)"),
        ("workbench.fem.model", "FEModel", "velocity_forces", "state update and inversion check"),
        ("workbench.fem.model", "FEModel", "displaced", "state update and inversion check"),
        ("workbench.fem.model", "FEModel", "check_inversion", "state update and inversion check"),
    )

    def __init__(self) -> None:
        self.parts: dict[str, list[float]] = {}
        self._stack: list[list[float]] = []
        self._saved: list[tuple[object, str, object]] = []

    def __enter__(self) -> _Breakdown:
        import importlib

        for module, cls, name, label in self.PARTS:
            owner = importlib.import_module(module)
            owner = getattr(owner, cls) if cls else owner
            fn = owner.__dict__[name] if cls else getattr(owner, name)
            self._saved.append((owner, name, fn))
            setattr(owner, name, self._wrap(fn, label))
        return self

    def __exit__(self, *exc: object) -> None:
        for owner, name, fn in reversed(self._saved):
            setattr(owner, name, fn)
        self._saved.clear()

    def _wrap(self, fn: Callable[..., object], label: str) -> Callable[..., object]:
        def timed(*args: object, **kwargs: object) -> object:
            c0, t0 = time.process_time(), time.perf_counter()
            self._stack.append([0.0, 0.0])
            try:
                return fn(*args, **kwargs)
            finally:
                dc, dw = time.process_time() - c0, time.perf_counter() - t0
                inner = self._stack.pop()
                part = self.parts.setdefault(label, [0.0, 0.0, 0.0])
                part[0] += dc - inner[0]
                part[1] += dw - inner[1]
                part[2] += 1
                if self._stack:
                    self._stack[-1][0] += dc
                    self._stack[-1][1] += dw

        return timed


def _breakdown(make: Callable[[], tuple[FEModel, dict[str, float]]], method: str, n: int,
               h: float) -> dict[str, object]:
    """Times n steps of ``method`` part by part (after one untimed step); prints and returns ms per step."""
    model, ctl = make()
    _one_step(model, ctl, method, h)
    with _Breakdown() as b:
        c0, t0 = time.process_time(), time.perf_counter()
        for _ in range(n):
            _one_step(model, ctl, method, h)
        cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    parts = {k: {"cpu_ms_per_step": 1000 * v[0] / n, "wall_ms_per_step": 1000 * v[1] / n, "calls_per_step": v[2] / n}
             for k, v in sorted(b.parts.items(), key=lambda kv: -kv[1][0])}
    rest_c = cpu - sum(v[0] for v in b.parts.values())
    rest_w = wall - sum(v[1] for v in b.parts.values())
    parts["other (Python glue)"] = {"cpu_ms_per_step": 1000 * rest_c / n, "wall_ms_per_step": 1000 * rest_w / n,
                                    "calls_per_step": 1.0}
    print(f"  where a {method} step's time goes ({n} steps; {1000 * cpu / n:.1f} ms CPU, {1000 * wall / n:.1f} ms "
          "wall per step, timers included):")
    for k, v in parts.items():
        share = v["cpu_ms_per_step"] / max(1000 * cpu / n, 1e-12)
        print(f"    {k:58s} {v['cpu_ms_per_step']:6.1f} ms CPU {v['wall_ms_per_step']:7.1f} ms wall "
              f"({100 * share:3.0f} % of CPU; {v['calls_per_step']:.2f} calls)")
    out: dict[str, object] = {"steps": n, "cpu_ms_per_step": 1000 * cpu / n, "wall_ms_per_step": 1000 * wall / n,
                              "parts": parts}
    if method == "linearised":
        sv = step_solver(model)
        out.update({"factorisations_per_step": sv.factorizations / (n + 1),
                    "cg_iterations_per_step": sv.iterations / (n + 1)})
        print(f"    kept factorisation: {sv.factorizations / (n + 1):.2f} factorisations and "
              f"{sv.iterations / (n + 1):.1f} CG iterations per step")
    return out


def _timed_steps(make: Callable[[], tuple[FEModel, dict[str, float]]], method: str, n: int, h: float,
                 repeats: int) -> tuple[list[float], list[float], FEModel, np.ndarray]:
    """Runs n steps of ``method`` ("linearised" or "implicit") on fresh models ``repeats`` times, after
    one untimed step (the first factorisation). Returns (wall s, CPU s, last model, its node positions
    after each step (n, nodes, 3))."""
    walls, cpus = [], []
    model, nodes = None, np.zeros(0)
    for _ in range(repeats):
        model, ctl = make()
        _one_step(model, ctl, method, h)
        xs = []
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(n):
            _one_step(model, ctl, method, h)
            xs.append(model.state.x)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        nodes = np.array(xs)
    assert model is not None
    return walls, cpus, model, nodes


def _one_step(model: FEModel, ctl: dict[str, float], method: str, h: float) -> None:
    if method == "linearised":
        step(model, h, ctl)
    else:
        implicit_step(model, h, ctl, newton=method == "newton")


def _dynamics(label: str, make: Callable[[], tuple[FEModel, dict[str, float]]], goal: float, repeats: int,
              duration: float, h: float, check_steps: int, breakdown_steps: int = 20) -> dict[str, object]:
    """Times the linearised and the implicit (chord) steps over ``duration``; the chord run's nodes
    against Newton's method on the same equations over the first ``check_steps`` steps; then the
    time of each part of both steps over ``breakdown_steps`` steps (0: none)."""
    n = int(round(duration / h))
    out: dict[str, object] = {"goal_real_time_factor": goal, "steps": n}
    for method in ("linearised", "implicit"):
        walls, cpus, model, nodes = _timed_steps(make, method, n, h, repeats)
        w, c = statistics.median(walls), statistics.median(cpus)
        extra = ""
        fig: dict[str, object] = {"ms_per_step": 1000 * w / n, "real_time_factor": duration / w,
                                  "cpu_ms_per_step": 1000 * c / n, "walls_s": walls, "ndof": model.ndof}
        if method == "implicit":
            st = implicit_step_stats(model)
            k = min(check_steps, n)
            _, _, ref_model, ref = _timed_steps(make, "newton", k, h, 1)
            span = float(np.abs(ref[-1] - ref_model.mesh.nodes).max())
            diff = float(np.abs(nodes[:k] - ref).max()) / span
            extra = (f"; {st.iterations / (st.steps or 1):.1f} corrections and {st.refreshes / (st.steps or 1):.2f} "
                     f"factorisations per step; nodes against Newton's method over {k} steps: {diff:.1e} of the "
                     "displacement [goal <= 1e-6]")
            fig.update({"corrections_per_step": st.iterations / (st.steps or 1),
                        "factorisations_per_step": st.refreshes / (st.steps or 1),
                        "newton_check_steps": k, "relative_difference_to_newton": diff})
        print(f"{label} ({model.ndof} dof), h = {1000 * h:.0f} ms, {n} steps, {method} step: median "
              f"{1000 * w / n:.1f} ms per step wall ({duration / w:.2f}x real time) [goal >= {goal:g}x], "
              f"{1000 * c / n:.1f} ms per step CPU ({duration / c:.2f}x){extra}")
        out[method] = fig
    if breakdown_steps:
        out["breakdown"] = {m: _breakdown(make, m, min(breakdown_steps, n), h) for m in ("linearised", "implicit")}
    return out


def _artisynth_coupled(geometry: Path, repeats: int, duration: float, h: float,
                       breakdown_steps: int = 20) -> dict[str, object]:
    from workbench.anatomy.artisynth import import_artisynth
    from workbench.anatomy.build import build_fe

    tj = import_artisynth(geometry.parents[2])

    def make() -> tuple[FEModel, dict[str, float]]:
        fe, _ = build_fe(tj, bones="coupled")
        return fe, ({"jaw_openers": 0.05} if "jaw_openers" in fe.control_names else {})

    return _dynamics("coupled tongue-jaw-hyoid (ArtiSynth import)", make, 1.0, repeats, duration, h, 10,
                     breakdown_steps)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="workbench bench fem", description=__doc__.splitlines()[0] if __doc__ else None)
    add_artisynth_argument(ap)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=0.5, help="simulated seconds per dynamics run")
    ap.add_argument("--h", type=float, default=0.01)
    ap.add_argument("--figures", nargs="?", const=str(figures_dir("fem")), default=None,
                    help="also write the README figures (PNG) to this folder and exit")
    ap.add_argument("--json", default=None, help="write the figures to this JSON file")
    ap.add_argument("--only", choices=("all", "static", "dynamics"), default="all",
                    help="run only the static cases or only the dynamics (default: all)")
    ap.add_argument("--breakdown-steps", type=int, default=20,
                    help="steps timed part by part per dynamics case and step method (0: no breakdown)")
    args = ap.parse_args(list(argv or []))
    if args.figures:
        for path in make_figures(Path(args.figures)):
            print(f"wrote {path}")
        return 0
    results: dict[str, object] = {"command": "workbench bench fem " + " ".join(list(argv or [])),
                                  "cpu_count": os.cpu_count(), "cholesky": cholesky_backend()}
    static, dynamics = args.only in ("all", "static"), args.only in ("all", "dynamics")
    geometry = tongue_geometry(args.artisynth)
    if geometry is None:
        print("ArtiSynth data not found (--artisynth DIR or $WORKBENCH_ARTISYNTH): the ArtiSynth cases are skipped")
    if static and geometry is not None:
        results["artisynth_static"] = _artisynth_static(geometry, args.repeats)
    mesh, fixed, what = tongue_mesh(geometry)
    print(f"sparse Cholesky: {cholesky_backend()}")
    print(f"mesh: {what}: {mesh.n_nodes} nodes, {mesh.n_elements} hex, {len(fixed)} fixed nodes, "
          f"{3 * (mesh.n_nodes - len(fixed))} free dofs")
    warm = build(mesh, fixed)
    static_solve(warm, {"GG": 0.01})  # compiles the element kernel once
    if static:
        _static_gg(mesh, fixed, args.repeats)
    if dynamics:
        _all_dynamics(mesh, fixed, geometry, args, results)
    load = os.getloadavg()[0]
    print(f"load average during the run: {load:.1f} on {os.cpu_count()} cores")
    results["load_average"] = load
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(results, indent=1) + "\n")
        sys.stdout.write(f"wrote {args.json}\n")
    return 0


def _static_gg(mesh: Mesh, fixed: np.ndarray, repeats: int) -> None:
    """Times the static equilibrium of the benchmark tongue under 10 % GG (printed only)."""
    ts, cs, its, disp = [], [], [], []
    for _ in range(repeats):
        model = build(mesh, fixed)
        t0, c0 = time.perf_counter(), time.process_time()
        r = static_solve(model, {"GG": 0.1})
        ts.append(time.perf_counter() - t0)
        cs.append(time.process_time() - c0)
        its.append(r.iterations)
        disp.append(float(np.linalg.norm(model.state.x - mesh.nodes, axis=1).max()))
    print(f"static equilibrium, 10 % GG: median {statistics.median(ts):.3f} s wall, {statistics.median(cs):.3f} s CPU "
          f"over {repeats} runs ({its[0]} Newton iterations, max displacement {1000 * disp[0]:.2f} mm; "
          "goal <= 3 s, aim 1 s)")


def _all_dynamics(mesh: Mesh, fixed: np.ndarray, geometry: Path | None, args: argparse.Namespace,
                  results: dict[str, object]) -> None:
    """The tongue-alone and coupled dynamics figures into ``results``."""
    def make() -> tuple[FEModel, dict[str, float]]:
        return build(mesh, fixed), {"GG": 0.1}

    results["tongue_alone_dynamics"] = _dynamics("tongue alone", make, 2.0, args.repeats, args.duration, args.h, 10,
                                                 args.breakdown_steps)
    n = int(round(args.duration / args.h))
    ref_nodes = forward_simulate(build(mesh, fixed), {"GG": 0.1}, args.duration, h=args.h).nodes
    # lagged tangent: the step matrix is refactorised every 10 steps only
    walls, cpus, diffs = [], [], []
    for _ in range(args.repeats):
        model = build(mesh, fixed)
        t0, c0 = time.perf_counter(), time.process_time()
        traj = forward_simulate(model, {"GG": 0.1}, args.duration, h=args.h, tangent_interval=10)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        diffs.append(float(np.linalg.norm(traj.nodes - ref_nodes, axis=2).max()))
    w, c = statistics.median(walls), statistics.median(cpus)
    motion = float(np.linalg.norm(ref_nodes - ref_nodes[0], axis=2).max())
    print(f"  with tangent_interval=10 (lagged step matrix, an approximation, not the default): {1000 * w / n:.1f} ms "
          f"per step wall ({args.duration / w:.2f}x real time), {1000 * c / n:.1f} ms CPU ({args.duration / c:.2f}x); "
          f"nodes differ from the per-step tangent run by at most {1e6 * diffs[0]:.1f} um over the run, "
          f"{100 * diffs[0] / motion:.1f} % of the largest node motion ({1000 * motion:.2f} mm)")
    results["tongue_alone_lagged_tangent_interval_10"] = {
        "ms_per_step": 1000 * w / n, "real_time_factor": args.duration / w, "cpu_ms_per_step": 1000 * c / n,
        "max_node_difference_um": 1e6 * diffs[0], "max_node_motion_mm": 1000 * motion,
        "difference_relative_to_motion": diffs[0] / motion, "walls_s": walls}
    if geometry is not None:
        results["coupled_dynamics"] = _artisynth_coupled(geometry, args.repeats, args.duration, args.h,
                                                         args.breakdown_steps)
