"""``workbench bench acoustics``: synthesis speed against real time, Helmholtz solve time at ~1e5 tets.

Options: ``--repeats N`` (default 5), ``--duration S`` audio seconds per run (default 1.0),
``--quick`` (smaller Helmholtz meshes, for smoke runs), ``--no-volume`` (skip the airway air-volume
Helmholtz case, which needs Gmsh).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Sequence

import numpy as np


def _median_time(fn, repeats: int) -> tuple[float, float]:
    """Median wall-clock and median process CPU time (s) of ``repeats`` calls."""
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


def main(argv: Sequence[str] | None = None) -> int:
    from workbench.acoustics.area import AreaFunction, uniform_tube
    from workbench.acoustics.formants import closed_phase_formants, measure_formants
    from workbench.acoustics.helmholtz import helmholtz_resonances
    from workbench.acoustics.timedomain import simulate
    from workbench.acoustics.tubemesh import straight_tube
    from workbench.acoustics.vowels import vowel_area_function

    ap = argparse.ArgumentParser(prog="workbench bench acoustics")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--duration", type=float, default=1.0)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--no-volume", action="store_true")
    args = ap.parse_args(list(argv or []))

    import os

    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print("time-domain synthesis, 40 sections, 44.1 kHz, two-mass glottis (median of "
          f"{args.repeats} runs of {args.duration:.1f} s audio)")
    a_frames = vowel_area_function("a", 40)
    i_frames = vowel_area_function("i", 40)
    moving = AreaFunction(a_frames.lengths, np.stack([a_frames.areas, i_frames.areas, a_frames.areas]),
                          np.array([0.0, 0.5 * args.duration, args.duration]))
    cases = {
        "uniform tube 17.5 cm": uniform_tube(0.175, 3e-4, 40),
        "/a/ (static)": a_frames,
        "/a/-/i/-/a/ (time-varying)": moving,
    }
    simulate(cases["uniform tube 17.5 cm"], 0.05)  # compile / load the kernel
    for label, af in cases.items():
        res = simulate(af, args.duration)
        t, c = _median_time(lambda af=af: simulate(af, args.duration), args.repeats)
        print(f"  {label:<28} wall {t * 1e3:7.1f} ms = {args.duration / t:6.1f}x real time; "
              f"CPU {c * 1e3:7.1f} ms = {args.duration / c:6.1f}x  ({res.substeps} steps/sample, f0 {res.f0:.0f} Hz)")
    tube = uniform_tube(0.175, 3e-4, 40)
    res = simulate(tube, args.duration, radiation="ideal")
    f = measure_formants(res.audio, res.fs, start=0.5 * args.duration)
    cp = closed_phase_formants(res.audio, res.fs, res.glottal_flow, delay=tube.length / 350.0,
                               start=0.5 * args.duration)
    print("  tube formants of the audio (ideal end): Burg over whole cycles " + ", ".join(f"{x:.0f}" for x in f)
          + " Hz; closed glottal phases " + ", ".join(f"{x:.0f}" for x in cp)
          + " Hz (reference 500, 1500, 2500, 3500)")

    layers, rings = (60, 4) if args.quick else (155, 6)
    mesh = straight_tube(0.175, np.sqrt(3e-4 / np.pi), n_layers=layers, n_rings=rings)
    reps = 1 if args.quick else max(1, min(3, args.repeats))
    out = {}

    def run() -> None:
        out["r"] = helmholtz_resonances(mesh, 4)

    t, c = _median_time(run, reps)
    r = out["r"]
    err = np.abs(r.frequencies / np.array([500.0, 1500.0, 2500.0, 3500.0]) - 1).max() * 100
    print(f"Helmholtz P1 FEM, uniform tube: {r.n_tets} tets, {r.n_dofs} unknowns: wall {t:.2f} s, CPU {c:.2f} s "
          f"(median of {reps}; assembly + shift-invert eigsh); F1-F4 "
          + ", ".join(f"{x:.1f}" for x in r.frequencies) + f" Hz, max error {err:.2f} %")
    if not args.no_volume:
        _bench_air_volume(args.quick, reps)
    return 0


def _bench_air_volume(quick: bool, reps: int) -> None:
    """Helmholtz on the tetrahedral mesh of the built-in airway fitted to the generic model (h = 1.3 mm,
    about 1e5 tets), closed and absorbing glottis, beside Webster of the same airway and SR."""
    import importlib.util

    if importlib.util.find_spec("gmsh") is None:
        print("air-volume Helmholtz skipped: Gmsh is not installed (pip install gmsh)")
        return
    from workbench.acoustics.airresonance import airway_resonances
    from workbench.acoustics.airvolume import prepare_airway
    from workbench.acoustics.airway import airway_for_model
    from workbench.anatomy.generic import default_model

    airway = airway_for_model(default_model())
    cut = prepare_airway(airway)
    h = 0.003 if quick else 0.0013
    out: dict = {}
    for glottis in ("closed", "absorbing"):

        def run(glottis: str = glottis) -> None:
            out["r"] = airway_resonances(airway, h, 4, glottis=glottis, prepared=cut)  # type: ignore[arg-type]

        t, c = _median_time(run, reps)
        r = out["r"]
        print(f"Helmholtz, air volume of the model airway ({r.area_function.length * 100:.1f} cm), glottis {glottis}: "
              f"{r.n_tets} tets, {r.n_dofs} unknowns, h = {h * 1e3:.1f} mm: wall {t:.1f} s "
              f"(mesh {r.mesh_seconds:.1f} s + solve {r.solve_seconds:.1f} s), CPU {c:.1f} s (median of {reps}); "
              f"volume {r.mesh_volume * 1e6:.3f} cm^3 vs surface {r.surface_volume * 1e6:.3f} cm^3")
        print("  F1-F4 Helmholtz " + "/".join(f"{x:.1f}" for x in r.helmholtz) + ", Webster "
              + "/".join(f"{x:.1f}" for x in r.webster) + f", SR (x {r.sr_factor:.3f}) "
              + "/".join(f"{x:.1f}" for x in r.sr) + " Hz")
