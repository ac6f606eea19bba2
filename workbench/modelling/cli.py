"""Sub-command ``workbench model compare A B --activate GGP=0.3``: one activation, two fibre sets."""

from __future__ import annotations

import argparse
import time

from workbench.errors import InputError

#: the files ``model compare`` writes into its output folder
COMPARE_FILES = ["before.ply", "after.ply", "compare.json"]


def _fibre_set(spec: str, model):  # noqa: ANN001, ANN202
    """``model`` (the model's own fibres) or a fibre-set file (.json, ArtiSynth .mac), checked on the mesh."""
    from workbench.modelling.fibre_files import check_fits, load_fibre_set

    if spec == "model":
        return model.editor.muscles
    muscles = load_fibre_set(spec, like=model.editor.muscles)
    check_fits(model.mesh, muscles, model.bundle_names)
    return muscles


def _cmd_compare(args: argparse.Namespace) -> int:
    from workbench.anatomy.simulate import parse_activation
    from workbench.modelling.build import load_editable
    from workbench.modelling.compare import compare
    from workbench.outputs import output_folder

    acts: dict[str, float] = {}
    for text in args.activate or []:
        name, spec = parse_activation(text)
        if isinstance(spec, tuple):
            raise InputError(f"{name}: model compare takes one activation value, not a time series", "--activate")
        acts[name] = float(spec)
    if not acts:
        raise InputError("give at least one --activate NAME=VALUE (a bundle such as GGP_L or a group such as GGP)",
                         "--activate")
    dest = output_folder(args.out, COMPARE_FILES + (["compare.png"] if args.figure else []), force=args.force,
                         command="model compare")
    model = load_editable(args.model)
    model.activations(acts)  # unknown names and out-of-range values are refused before any solve
    before = _fibre_set(args.a, model)
    after = _fibre_set(args.b, model)
    t0 = time.perf_counter()
    res = compare(model, before, after, acts, load_steps=args.load_steps)
    dt = time.perf_counter() - t0
    names = COMPARE_FILES + (["compare.png"] if args.figure else [])
    with dest as folder:
        res.write(folder.file(COMPARE_FILES[0]).parent)
        if args.figure:
            from workbench.modelling.compare import plot_comparison

            plot_comparison(res, folder.file("compare.png"))
        for name in names:
            folder.written(name)
    print(f"model {args.model}: {model.mesh.n_nodes} nodes, {model.mesh.n_elements} elements; A = {args.a}, "
          f"B = {args.b}; two static solves in {dt:.1f} s")
    print(res.format())
    extra = f", {dest.out / 'compare.png'}" if args.figure else ""
    print(f"wrote {dest.out / 'before.ply'}, {dest.out / 'after.ply'}, {dest.out / 'compare.json'}{extra}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``compare`` to the ``workbench model`` group (made by :mod:`workbench.anatomy.cli`)."""
    from workbench.anatomy.cli import MODEL_COMMANDS

    if not MODEL_COMMANDS:
        return
    q = MODEL_COMMANDS[-1].add_parser(
        "compare", help="the same activation with two fibre sets: surface difference, tip and dorsum, bundles")
    q.add_argument("a", help="fibre set A: 'model' (the model's own fibres) or a .json / ArtiSynth .mac file")
    q.add_argument("b", help="fibre set B, likewise")
    q.add_argument("--activate", "-a", action="append", metavar="NAME=VALUE",
                   help="activation 0..1 of a bundle (GGP_L) or a group (GGP, both sides); repeat for several")
    q.add_argument("--model", default="builtin",
                   help="the mesh: 'builtin', 'artisynth:PATH', a subject folder (workbench mesh subject) or a "
                        "model folder (default builtin)")
    q.add_argument("--load-steps", type=int, default=2, help="load steps of each static solve (default 2)")
    q.add_argument("--out", default="compare", help="output folder (before.ply, after.ply, compare.json), "
                   "written whole or not at all")
    q.add_argument("--figure", action="store_true", help="also write compare.png: the two surfaces overlaid")
    q.add_argument("--force", action="store_true", help="replace --out even when it holds other files")
    q.set_defaults(func=_cmd_compare)
