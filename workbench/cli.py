"""Oral workbench: MRI segmentation, FE tongue-jaw-hyoid models, inverse and acoustic simulation.

The ``workbench`` command line. Each domain package contributes its sub-commands through a ``cli`` module with a function
``register(subparsers)`` that adds parsers whose ``func`` default takes the parsed arguments and
returns an exit code. Errors the workbench raises on purpose are printed as one line, exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from workbench.errors import WorkbenchError

#: Modules that contribute sub-commands (each has ``register(subparsers)``).
COMMAND_MODULES = (
    "workbench.imaging.cli",  # phantom, volume info/convert, figures of slices
    "workbench.segmentation.cli",  # segment, protocol segmentation
    "workbench.app.cli",  # serve
    "workbench.anatomy.cli",  # import artisynth, model info, simulate
    "workbench.meshing.cli",  # mesh (FE meshing, registration, transfer)
    "workbench.inverse.cli",  # inverse
    "workbench.acoustics.cli",  # acoustics resonances | synth | helmholtz
)

#: ``workbench bench NAME`` runs ``main(argv)`` of these modules.
BENCHMARKS = {
    "segmentation": "workbench.segmentation.bench",
    "app": "workbench.app.bench",
    "fem": "workbench.fem.bench",
    "anatomy": "workbench.anatomy.bench",
    "meshing": "workbench.meshing.bench",
    "inverse": "workbench.inverse.bench",
    "acoustics": "workbench.acoustics.bench",
    "server": "server.bench",
    "phantom": "workbench.imaging.bench",
}

#: ``workbench demo [NAME]`` runs ``run_demo(args)`` of these modules.
DEMOS = {
    "segmentation": "workbench.app.demo",
    "inverse": "workbench.inverse.demo",
    "acoustics": "workbench.acoustics.demo",
}


def _cmd_plugins(args: argparse.Namespace) -> int:
    from workbench.registry import registry

    reg = registry()
    rows = reg.describe()
    print(f"{'extension point':<22} {'name':<16} {'provided by':<24} target")
    for p in rows:
        print(f"{p.point:<22} {p.name:<16} {p.distribution:<24} {p.target}")
    broken = reg.broken()
    if broken:
        print(f"\n{len(broken)} plugin(s) could not be loaded and were skipped:")
        for b in broken:
            print(f"  {b.point}/{b.name} ({b.target}): {b.error}")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    mod = importlib.import_module(BENCHMARKS[args.name])
    return int(mod.main(args.rest) or 0)


def _cmd_demo(args: argparse.Namespace) -> int:
    mod = importlib.import_module(DEMOS[args.name])
    return int(mod.run_demo(args) or 0)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="workbench", description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("plugins", help="list installed plugins per extension point, and broken ones")
    p.set_defaults(func=_cmd_plugins)

    p = sub.add_parser("bench", help="run a benchmark and print its figures (medians)")
    p.add_argument("name", choices=sorted(BENCHMARKS))
    p.add_argument("rest", nargs=argparse.REMAINDER, help="arguments passed to the benchmark")
    p.set_defaults(func=_cmd_bench)

    p = sub.add_parser("demo", help="open the workbench on generated data (default: segmentation in the browser)")
    p.add_argument("name", nargs="?", default="segmentation", choices=sorted(DEMOS))
    p.add_argument("--host", default="127.0.0.1", help="interface to bind (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8080)
    p.add_argument("--out", default=None, help="output folder for demos that write files")
    p.add_argument("--no-browser", action="store_true", help="run headless and exit when done (for scripts)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--with-jaw", action="store_true",
                   help="inverse demo on the coupled tongue-jaw-hyoid model, jaw muscles too")
    p.set_defaults(func=_cmd_demo)

    for modname in COMMAND_MODULES:
        try:
            mod = importlib.import_module(modname)
        except ModuleNotFoundError as exc:
            if exc.name == modname:
                continue  # that package contributes no commands
            raise
        mod.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.version:
        from workbench import __version__

        print(__version__)
        return 0
    if not getattr(args, "func", None):
        parser.print_help()
        return 1
    try:
        return int(args.func(args) or 0)
    except WorkbenchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
