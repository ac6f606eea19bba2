"""``workbench acoustics ...``: resonances, synthesis, Helmholtz, area functions from airways.

AREA arguments are CSV files (see :mod:`workbench.acoustics.area`) or built-ins: ``vowel:a``,
``vowel:i``, ``vowel:u``, ``tube`` or ``tube:LENGTH_CM:AREA_CM2`` (default 17.5 cm, 3 cm^2), or
``airway:PATH.obj`` / ``airway:default`` / ``airway:model`` (the area function of an airway surface
from 20 planes, after :func:`~workbench.acoustics.airvolume.prepare_airway` has cut it where its
glottis or mouth opening is not a clean planar ring; ``model`` is the built-in airway fitted to the
generic tongue-jaw model).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any, Literal

from workbench.errors import InputError


def _airway_surface(spec: str) -> Any:
    from workbench.acoustics.sources import airway_surface

    return airway_surface(spec.split(":", 1)[1])


def _airway_area(spec: str) -> tuple[Any, Any]:
    from workbench.acoustics.sources import airway_area

    return airway_area(spec.split(":", 1)[1])


def resolve_area(spec: str, n_sections: int | None = None) -> Any:
    """An :class:`~workbench.acoustics.area.AreaFunction` from a CSV path or a built-in name."""
    from workbench.acoustics.area import load_area_csv, uniform_tube
    from workbench.acoustics.vowels import vowel_area_function

    if spec.startswith("airway:"):
        af = _airway_area(spec)[0]
    elif spec.startswith("vowel:"):
        af = vowel_area_function(spec.split(":", 1)[1])
    elif spec.startswith("published:"):
        from workbench.acoustics.published import published_area_function

        parts = spec.split(":")
        if len(parts) != 3:
            raise InputError(f"cannot read {spec!r}; use published:SET:VOWEL, e.g. published:story2008:i", "AREA")
        af = published_area_function(parts[1], parts[2])
    elif spec == "tube" or spec.startswith("tube:"):
        parts = spec.split(":")[1:]
        try:
            length = float(parts[0]) if parts else 17.5
            area = float(parts[1]) if len(parts) > 1 else 3.0
        except ValueError as exc:
            raise InputError(f"cannot read {spec!r}; use tube:LENGTH_CM:AREA_CM2", "AREA") from exc
        af = uniform_tube(length * 1e-2, area * 1e-4, n_sections or 40)
    else:
        af = load_area_csv(Path(spec))
    if n_sections:
        af = af.resample(n_sections)
    check_area(af, spec)
    return af


#: Webster FE elements per metre (the default of :func:`~workbench.acoustics.webster.webster_resonances`)
WEBSTER_ELEMENTS_PER_M = 2000.0
#: bytes per Webster element (matrices, eigenvectors, work arrays), a generous estimate
WEBSTER_BYTES_PER_ELEMENT = 8 * 64


def check_area(af: Any, spec: str) -> None:
    """Refuses an area function with a section of zero area (its resonances are undefined) or one too long
    for the memory the 1D models would take; the message names the section (1-based) and ``spec``."""
    import numpy as np

    from workbench.memory import check_allocation

    areas = np.atleast_2d(np.asarray(af.areas, dtype=np.float64))
    bad = np.flatnonzero(np.any(areas <= 0.0, axis=0))
    if bad.size:
        i = int(bad[0])
        raise InputError(f"section {i + 1} of {af.n_sections} has area {float(areas[:, i].min()) * 1e4:g} cm^2; every "
                         "section needs an area > 0 (a closed section leaves the resonances undefined)", spec)
    n_el = float(np.sum(np.maximum(2.0, np.ceil(np.asarray(af.lengths, dtype=np.float64) * WEBSTER_ELEMENTS_PER_M))))
    check_allocation(n_el, WEBSTER_BYTES_PER_ELEMENT,
                     f"a tract {af.length * 100:.4g} cm long ({n_el:.3g} Webster elements)", spec)


def _fmt(values: Any) -> str:
    return "  ".join(f"{v:8.1f}" for v in values)


def _cmd_resonances(args: argparse.Namespace) -> int:
    from workbench.acoustics.chain import lossless_resonances, lossy_resonances
    from workbench.acoustics.walls import tract_losses
    from workbench.acoustics.webster import webster_resonances

    af = resolve_area(args.area, args.sections)
    lossless = lossless_resonances(af, args.n, c=args.c)
    webster = webster_resonances(af, args.n, c=args.c).frequencies
    lossy = lossy_resonances(af, args.n, c=args.c, radiation=args.radiation, walls=args.walls)
    wall = tract_losses(args.walls).wall
    webster_walls = None if wall is None else webster_resonances(af, args.n, c=args.c, wall=wall).frequencies
    if args.json:
        out = {"length_m": af.length, "walls": args.walls, "lossless": lossless.tolist(), "webster": webster.tolist(),
               "with_losses": lossy.tolist()}
        if webster_walls is not None:
            out["webster_walls"] = webster_walls.tolist()
        print(json.dumps(out))
        return 0
    names = "  ".join(f"{'F' + str(i + 1):>8}" for i in range(args.n))
    print(f"area function: {args.area} ({af.n_sections} sections, {af.length * 100:.2f} cm), c = {args.c} m/s")
    print(f"{'(Hz)':<50}{names}")
    print(f"{'lossless, chain matrix (closed-open)':<50}{_fmt(lossless)}")
    print(f"{'lossless, Webster FE (curvature corrected)':<50}{_fmt(webster)}")
    if webster_walls is not None:
        print(f"{'Webster FE, ' + args.walls + ' walls, ideal lips':<50}{_fmt(webster_walls)}")
    print(f"{'with losses (' + args.walls + ' walls, ' + args.radiation + ' radiation)':<50}{_fmt(lossy)}")
    return 0


#: bytes per audio sample the synthesis holds (audio, flow, fold positions, pressures, analysis copies)
SYNTH_BYTES_PER_SAMPLE = 8 * 12


def _cmd_synth(args: argparse.Namespace) -> int:
    from workbench.memory import check_allocation
    from workbench.outputs import check_output_file

    # checked before the synthesis modules (and their compiled kernels) load
    if args.out:
        check_output_file(args.out, "WAV file")
    if not (args.duration > 0 and args.duration < float("inf")):
        raise InputError(f"must be a number of seconds > 0, got {args.duration}", "--duration")
    check_allocation(args.duration * args.fs, SYNTH_BYTES_PER_SAMPLE,
                     f"{args.duration:g} s of audio at {args.fs} Hz", "--duration")

    from workbench.acoustics.formants import closed_phase_formants, measure_formants
    from workbench.acoustics.glottis import TwoMassGlottis
    from workbench.acoustics.timedomain import simulate, write_wav

    af = resolve_area(args.area, args.sections)
    glottis = TwoMassGlottis(q=args.q, ps=args.ps, ag01=args.rest_area * 1e-4, ag02=args.rest_area * 1e-4)
    simulate(af, 0.01, fs=args.fs, glottis=glottis)  # load the compiled kernel before timing
    t0 = time.perf_counter()
    res = simulate(af, args.duration, fs=args.fs, glottis=glottis, c=args.c, loss_scale=args.loss_scale,
                   radiation=args.radiation, walls=args.walls)
    elapsed = time.perf_counter() - t0
    formants = measure_formants(res.audio, res.fs, n_formants=4, max_formant=args.max_formant,
                                start=0.5 * args.duration)
    try:
        closed = closed_phase_formants(res.audio, res.fs, res.glottal_flow, delay=af.length / args.c,
                                       n_formants=4, max_formant=args.max_formant, start=0.5 * args.duration)
    except InputError:  # the glottis hardly closes (breathy): no closed phases to analyse
        closed = None
    if args.out:
        write_wav(args.out, res.audio, res.fs)
    if args.json:
        print(json.dumps({"formants": formants.tolist(), "walls": args.walls, "f0": res.f0, "fs": res.fs,
                          "seconds": elapsed,
                          "out": args.out, "closed_phase_formants": None if closed is None else closed.tolist()}))
        return 0
    print(f"synthesized {args.duration:.2f} s at {res.fs} Hz ({res.substeps:.2f} solver steps per sample, {args.walls} "
          f"walls) in {elapsed:.3f} s ({args.duration / elapsed:.0f}x real time); f0 = {res.f0:.0f} Hz")
    if args.out:
        print(f"wrote {args.out}")
    print(f"{'formants of the audio (Burg, Hz; as recordings)':<50}"
          + "  ".join(f"F{i + 1} {f:7.1f}" for i, f in enumerate(formants)))
    if closed is not None:
        print(f"{'closed glottal phases only (Hz; tract resonances)':<50}"
              + "  ".join(f"F{i + 1} {f:7.1f}" for i, f in enumerate(closed)))
    return 0


def _cmd_helmholtz_volume(args: argparse.Namespace) -> int:
    from workbench.acoustics.airresonance import airway_resonances

    if not args.area.startswith("airway:"):
        raise InputError("--volume needs an airway surface: airway:default, airway:model or airway:PATH.obj", "AREA")
    if args.n < 3:
        raise InputError("must be >= 3 with --volume", "--n")
    glottis: Literal["closed", "absorbing"] = "closed" if args.glottis == "closed" else "absorbing"
    r = airway_resonances(_airway_surface(args.area), args.h_mm * 1e-3, args.n, c=args.c, glottis=glottis,
                          remesh=args.remesh)
    if args.figure:
        from workbench.acoustics.airfigure import plot_air_volume

        plot_air_volume({args.area: r}, args.figure)
    if args.json:
        print(json.dumps(r.as_dict()))
        return 0
    print(f"air volume of {args.area}: tract {r.area_function.length * 100:.2f} cm, closed surface "
          f"{r.surface_volume * 1e6:.2f} cm^3, mouth cap {r.mouth_area * 1e4:.2f} cm^2, glottis cap "
          f"{r.glottis_area * 1e4:.2f} cm^2")
    print(f"{r.n_tets} tetrahedra (h = {args.h_mm:g} mm), {r.n_dofs} unknowns, mesh volume "
          f"{r.mesh_volume * 1e6:.2f} cm^3 ({(r.mesh_volume / r.surface_volume - 1) * 100:+.2f} %); "
          f"meshed in {r.mesh_seconds:.1f} s, solved in {r.solve_seconds:.1f} s (glottis {glottis})")
    names = "  ".join(f"{'F' + str(i + 1):>8}" for i in range(args.n))
    print(f"{'(Hz)':<30}{names}")
    print(f"{'Helmholtz 3D, air volume':<30}{_fmt(r.helmholtz)}")
    print(f"{'Webster 1D, same airway':<30}{_fmt(r.webster)}")
    print(f"{'SR (length x ' + format(r.sr_factor, '.3f') + ')':<30}{_fmt(r.sr)}")
    if args.figure:
        print(f"wrote {args.figure}")
    return 0


def _cmd_helmholtz(args: argparse.Namespace) -> int:
    if args.volume:
        return _cmd_helmholtz_volume(args)
    args.glottis = args.glottis or "closed"

    from workbench.acoustics.airway import default_centre_line
    from workbench.acoustics.helmholtz import helmholtz_resonances
    from workbench.acoustics.sources import bent_along
    from workbench.acoustics.tubemesh import tube_from_area_function
    from workbench.acoustics.webster import scaled_resonances, webster_resonances

    if args.area.startswith("airway:"):  # sweep along the airway's own centre line
        af, centre = _airway_area(args.area)
        if args.sections:
            af = af.resample(args.sections)
    else:
        af = resolve_area(args.area, args.sections)
        centre = default_centre_line(200) if args.bent else None
    if centre is not None:  # Webster sees the (length-scaled) line's curvature
        af = bent_along(af, centre)
    mesh = tube_from_area_function(af, centre, layers_per_m=args.layers_per_cm * 100, n_rings=args.rings)
    t0 = time.perf_counter()
    res = helmholtz_resonances(mesh, args.n, c=args.c, glottis=args.glottis)
    elapsed = time.perf_counter() - t0
    web = webster_resonances(af, args.n, c=args.c).frequencies
    out: dict[str, Any] = {"tets": res.n_tets, "seconds": elapsed, "helmholtz": res.frequencies.tolist(),
                           "webster": web.tolist()}
    if args.glottis == "closed" and args.n >= 3:
        factor, sr = scaled_resonances(af, res.frequencies, n=args.n, c=args.c)
        out.update(sr_factor=factor, sr=sr.tolist())
    if args.json:
        print(json.dumps(out))
        return 0
    shape = "airway" if args.area.startswith("airway:") else ("bent" if args.bent else "straight")
    print(f"{res.n_tets} tetrahedra, {res.n_dofs} unknowns, solved in {elapsed:.2f} s "
          f"({shape} centre line, glottis {args.glottis})")
    print(f"{'Helmholtz 3D (Hz)':<30}{_fmt(res.frequencies)}")
    print(f"{'Webster 1D (Hz)':<30}{_fmt(web)}")
    if "sr" in out:
        print(f"{'SR (length x ' + format(out['sr_factor'], '.3f') + ')':<30}{_fmt(out['sr'])}")
    return 0


def _cmd_area(args: argparse.Namespace) -> int:
    from workbench.acoustics.airvolume import prepare_airway
    from workbench.acoustics.airway import area_function_from_airway, default_airway, load_airway
    from workbench.acoustics.area import save_area_csv
    from workbench.outputs import check_output_file

    check_output_file(args.out, "CSV file")
    airway = default_airway() if args.airway == "default" else load_airway(args.airway, frame=args.frame)
    if not args.keep_openings:
        airway = prepare_airway(airway)
    af, _, _ = area_function_from_airway(airway, n_planes=args.planes)
    save_area_csv(af, args.out)
    print(f"centre line {af.length * 100:.2f} cm, {args.planes} planes; areas (cm^2): "
          + " ".join(f"{a * 1e4:.2f}" for a in af.areas))
    print(f"wrote {args.out}")
    return 0


def _cmd_vowel(args: argparse.Namespace) -> int:
    from workbench.acoustics.area import save_area_csv
    from workbench.acoustics.vowels import vowel_area_function
    from workbench.outputs import check_output_file

    check_output_file(args.out, "CSV file")
    save_area_csv(vowel_area_function(args.vowel, args.sections or 44), args.out)
    print(f"wrote {args.out}")
    return 0


def _walls_option(q: argparse.ArgumentParser) -> None:
    from workbench.acoustics.walls import DEFAULT_WALLS, WALL_MODELS

    q.add_argument("--walls", choices=WALL_MODELS, default=DEFAULT_WALLS,
                   help="rigid: lossless hard walls; lossy: resistive losses of van den Doel & Ascher; yielding: "
                        "soft-tissue walls with mass, resistance and stiffness (Ishizaka et al. 1975) "
                        f"(default {DEFAULT_WALLS})")


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("acoustics", help="vocal-tract acoustics: resonances, synthesis, Helmholtz, area functions")
    sub = p.add_subparsers(dest="acoustics_command", metavar="ACTION")
    sub.required = True

    def common(q: argparse.ArgumentParser) -> None:
        q.add_argument("area", metavar="AREA",
                       help="area-function CSV, or vowel:a|i|u, tube[:LENGTH_CM:AREA_CM2], airway:OBJ|default, "
                            "published:SET:VOWEL (e.g. published:story2008:i)")
        q.add_argument("--sections", type=int, default=None, help="resample to this many equal sections")
        q.add_argument("--c", type=float, default=350.0, help="speed of sound, m/s (default 350)")
        q.add_argument("--json", action="store_true", help="print JSON instead of a table")

    q = sub.add_parser("resonances", help="1D frequency-domain resonances F1-F4, lossless and with losses")
    common(q)
    q.add_argument("--n", type=int, default=4)
    q.add_argument("--radiation", choices=("ideal", "inertance", "piston"), default="piston")
    _walls_option(q)
    q.set_defaults(func=_cmd_resonances)

    q = sub.add_parser("synth", help="time-domain synthesis with a two-mass glottis; prints the audio's formants")
    common(q)
    q.add_argument("--out", default=None, help="WAV file to write")
    q.add_argument("--duration", type=float, default=0.5, help="seconds (default 0.5)")
    q.add_argument("--fs", type=int, default=44100)
    q.add_argument("--q", type=float, default=0.6, help="glottal tension factor (f0 about 185 q Hz)")
    q.add_argument("--ps", type=float, default=500.0, help="lung pressure, Pa (default 500)")
    q.add_argument("--rest-area", type=float, default=0.0,
                   help="glottal rest area of each slit, cm^2 (default 0: adducted folds; 0.05 is Ishizaka & "
                        "Flanagan's slightly abducted glottis)")
    q.add_argument("--loss-scale", type=float, default=1.0, help="factor on d0 and D0")
    q.add_argument("--radiation", choices=("ideal", "piston"), default="piston")
    _walls_option(q)
    q.add_argument("--max-formant", type=float, default=5000.0, help="formant ceiling, Hz (5000 male, 5500 female)")
    q.set_defaults(func=_cmd_synth)

    q = sub.add_parser("helmholtz", help="3D Helmholtz resonances (P1 FEM on a swept tube mesh, or on the airway's "
                       "own air volume with --volume) with Webster and SR")
    common(q)
    q.add_argument("--n", type=int, default=4)
    q.add_argument("--layers-per-cm", type=float, default=4.0, help="mesh layers per cm of centre line")
    q.add_argument("--rings", type=int, default=4, help="rings of the cross-section grid")
    q.add_argument("--bent", action="store_true", help="sweep along the built-in bent centre line")
    q.add_argument("--glottis", choices=("closed", "absorbing"), default=None,
                   help="glottis condition (default: closed for the swept tube, absorbing with --volume)")
    q.add_argument("--volume", action="store_true",
                   help="mesh the air volume bounded by the airway surface itself (Gmsh tetrahedra); AREA = airway:...")
    q.add_argument("--h-mm", type=float, default=2.0, help="tetrahedron size with --volume, mm (default 2)")
    q.add_argument("--remesh", action="store_true",
                   help="with --volume: let Gmsh remesh the surface at the tetrahedron size (default: keep it)")
    q.add_argument("--figure", default=None, help="with --volume: PNG of the mid-sagittal section and modes F1-F3")
    q.set_defaults(func=_cmd_helmholtz)

    q = sub.add_parser("area", help="area function of an airway surface (OBJ, metres) or the built-in one")
    q.add_argument("airway", help="airway OBJ file, or 'default'")
    q.add_argument("--out", required=True, help="CSV to write")
    q.add_argument("--planes", type=int, default=20)
    q.add_argument("--frame", choices=("artisynth", "ras"), default="artisynth")
    q.add_argument("--keep-openings", action="store_true",
                   help="use the surface as it is (default: cut it 1 mm above a glottis opening and at the lips "
                        "where the openings are not clean planar rings)")
    q.set_defaults(func=_cmd_area)

    q = sub.add_parser("vowel", help="write the built-in /a/, /i/ or /u/ area function as CSV")
    q.add_argument("vowel", choices=("a", "i", "u"))
    q.add_argument("--out", required=True)
    q.add_argument("--sections", type=int, default=None)
    q.set_defaults(func=_cmd_vowel)
