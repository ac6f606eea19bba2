"""Sub-commands: ``workbench import artisynth``, ``workbench model info|builtin``, ``workbench simulate``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING

from workbench.errors import InputError

if TYPE_CHECKING:
    from workbench.anatomy.model import TongueJawModel


def _load_model(spec: str):  # noqa: ANN202
    from workbench.anatomy.generic import default_model
    from workbench.anatomy.model import TongueJawModel

    if spec in ("builtin", "default", "generic"):
        return default_model()
    return TongueJawModel.load(spec)


def _save_model(model: TongueJawModel, out: str, force: bool, command: str) -> Path:
    """Writes a model folder (model.json + arrays.npz) whole or not at all (:mod:`workbench.outputs`)."""
    from workbench.outputs import output_folder

    dest = output_folder(out, MODEL_FILES, force=force, command=command)
    with dest as folder:
        model.save(folder.file(MODEL_FILES[0]).parent)
        for name in MODEL_FILES:
            folder.written(name)
    return dest.out


#: the files of a model folder
MODEL_FILES = ["model.json", "arrays.npz"]

#: the ``workbench model`` sub-command group once registered, for packages that add commands to it
MODEL_COMMANDS: list[argparse._SubParsersAction] = []


def _cmd_import(args: argparse.Namespace) -> int:
    from workbench.anatomy.artisynth import import_artisynth
    from workbench.outputs import output_folder

    output_folder(args.out, MODEL_FILES, force=args.force, command="import artisynth")  # checked up front
    model = import_artisynth(args.path)
    out = _save_model(model, args.out, args.force, "import artisynth")
    s = model.summary()
    print(f"imported {s['nodes']} nodes, {s['elements']['hex8']} hexes, {len(s['bundles'])} bundles, "
          f"{s['volume_cm3']:.1f} cm^3 -> {out}")
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    model = _load_model(args.model)
    s = model.summary()
    if args.json:
        print(json.dumps(s, indent=1))
        return 0
    print(f"model {s['name']}: {s['nodes']} nodes, elements {s['elements']}, volume {s['volume_cm3']:.1f} cm^3")
    print(f"attachments: {s['attachments']}")
    for name, b in s["bodies"].items():
        print(f"body {name}: {b['mass_kg'] * 1e3:.1f} g{' (fixed)' if b['fixed'] else ''}")
    print(f"{'bundle':<10} {'elements':>8} {'fibres':>6} {'fmax N':>7}")
    for name, b in s["bundles"].items():
        print(f"{name:<10} {b['elements']:>8} {b['fibres']:>6} {b['max_force_N']:>7.2f}")
    print("jaw muscles: " + " ".join(s["jaw_muscles"]))
    if s["disabled_muscles"]:
        print("disabled (replaced by tongue bundles): " + " ".join(s["disabled_muscles"]))
    if args.exciters:
        for e in model.exciters:
            print(f"exciter {e.name:<16} {e.kind:<9} -> {', '.join(e.target_names())}")
    else:
        print(f"{s['exciters']} exciters (list them with --exciters)")
    return 0


def _cmd_builtin(args: argparse.Namespace) -> int:
    from workbench.anatomy.generic import default_model

    out = _save_model(default_model(), args.out, args.force, "model builtin")
    print(f"built-in generic model written to {out}")
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    from workbench.anatomy.simulate import parse_activation, ramp, simulate
    from workbench.outputs import output_folder

    names = ["motion.npz", "motion.csv"] + (["midsagittal.png"] if args.plot else [])
    dest = output_folder(args.out, names, force=args.force, command="simulate")
    model = _load_model(args.model)
    acts = {}
    for text in args.activate or []:
        name, spec = parse_activation(text)
        if args.ramp and not isinstance(spec, tuple):
            spec = ramp(float(spec), args.ramp)
        acts[name] = spec
    if not acts:
        raise InputError("give at least one --activate NAME=VALUE (see 'workbench model info --exciters')", "--activate")
    res = simulate(model, acts, mode=args.mode, bones=args.bones, muscles=args.muscles, duration=args.duration,
                   h=args.h, record_every=args.record_every)
    out = dest.out
    with dest as folder:
        res.save_npz(folder.file("motion.npz"))
        folder.written("motion.npz")
        res.save_csv(folder.file("motion.csv"))
        folder.written("motion.csv")
        if args.plot:
            from workbench.anatomy.plots import plot_contours, plot_jaw

            label = ", ".join(f"{k}" for k in acts)
            if res.bones == "coupled":
                plot_jaw(model, {label: res}, folder.file("midsagittal.png"))
            else:
                plot_contours(model, {label: res}, folder.file("midsagittal.png"), ncols=1)
            folder.written("midsagittal.png")
    tip = res.landmarks.get("tongue_tip")
    print(f"{res.mode} simulation ({res.bones} bones, {res.muscles}) of {', '.join(acts)}: "
          f"{len(res.times)} frames in {res.wall_time:.2f} s; {res.info}")
    if tip is not None:
        d = (tip[-1] - tip[0]) * 1e3
        print(f"tongue tip moved (x, y, z) = ({d[0]:+.2f}, {d[1]:+.2f}, {d[2]:+.2f}) mm")
    if "upper_incisor" in res.landmarks and "lower_incisor" in res.landmarks:
        import numpy as np

        g = np.linalg.norm(res.landmarks["upper_incisor"] - res.landmarks["lower_incisor"], axis=1) * 1e3
        print(f"incisor gap {g[0]:.2f} -> {g[-1]:.2f} mm")
    if args.plot:
        print(f"plot: {out / 'midsagittal.png'}")
    print(f"motion: {out / 'motion.npz'}, {out / 'motion.csv'}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("import", help="import a model from another system into the workbench format")
    sub = p.add_subparsers(dest="import_kind", metavar="KIND", required=True)
    q = sub.add_parser("artisynth", help="the ArtiSynth generic tongue + jaw-hyoid model (artisynth_models layout)")
    q.add_argument("path", help="folder holding models/tongue3d, models/jawTongue (and models/dynjaw)")
    q.add_argument("--out", required=True, help="output model folder (model.json + arrays.npz), written whole")
    q.add_argument("--force", action="store_true", help="replace --out even when it holds other files")
    q.set_defaults(func=_cmd_import)

    p = subparsers.add_parser("model", help="inspect or export tongue-jaw-hyoid models")
    sub = p.add_subparsers(dest="model_cmd", metavar="CMD", required=True)
    MODEL_COMMANDS[:] = [sub]
    q = sub.add_parser("info", help="counts, bundles, bodies, muscles and exciters of a model")
    q.add_argument("model", nargs="?", default="builtin", help="model folder or 'builtin' (default)")
    q.add_argument("--json", action="store_true")
    q.add_argument("--exciters", action="store_true", help="list every exciter (activation name)")
    q.set_defaults(func=_cmd_info)
    q = sub.add_parser("builtin", help="write the built-in generic model to a folder")
    q.add_argument("--out", required=True, help="output model folder (model.json + arrays.npz), written whole")
    q.add_argument("--force", action="store_true", help="replace --out even when it holds other files")
    q.set_defaults(func=_cmd_builtin)

    p = subparsers.add_parser("simulate", help="forward simulation of muscle activations")
    p.add_argument("--model", default="builtin", help="model folder or 'builtin' (default)")
    p.add_argument("--activate", "-a", action="append", metavar="NAME=VALUE",
                   help="activation of an exciter (bundle, segment, jaw muscle, group): NAME=0.1 or "
                        "NAME=t0:a0,t1:a1 (time series, s); repeat for several")
    p.add_argument("--mode", choices=["static", "dynamic"], default="static",
                   help="static: equilibrium; dynamic: integrate over --duration")
    p.add_argument("--bones", choices=["fixed", "coupled"], default="fixed",
                   help="fixed: attachments fixed (tongue only); coupled: mandible, hyoid and jaw muscles")
    p.add_argument("--muscles", choices=["fibres", "continuum"], default="fibres")
    p.add_argument("--duration", type=float, default=0.5, help="s (dynamic mode)")
    p.add_argument("--h", type=float, default=0.01, help="time step, s")
    p.add_argument("--ramp", type=float, default=0.0, help="ramp constant activations from 0 over this time, s")
    p.add_argument("--record-every", type=int, default=1)
    p.add_argument("--out", default="simulation", help="output folder (motion.npz, motion.csv), written whole or "
                   "not at all")
    p.add_argument("--force", action="store_true", help="replace --out even when it holds other files")
    p.add_argument("--plot", action="store_true", help="also write midsagittal.png")
    p.set_defaults(func=_cmd_simulate)
