"""The ``spcp`` command. The only place that turns errors into exit codes.

Each subcommand lives in ``spcp/commands/<name>.py`` with two functions:
``add_arguments(parser)`` and ``run(args) -> int | None``. Library code raises
:class:`spcp.errors.InputError` for bad input; here it becomes one line on stderr,
``spcp <command>: <file>: <problem>``, and exit code 2, never a traceback.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from spcp import progress
from spcp.errors import InputError

#: subcommand name -> (module under spcp.commands, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("simulate", "simulated film thickness (um) at each point of a capture's cloud"),
    "ingest": ("ingest", "build the Eq. 7-13 dataset (Parquet) from capture folders"),
    "booth": ("booth", "write virtual spray booth captures (groups A, B, lure), or paint "
                        "trajectories on one (booth paint)"),
    "train": ("train", "train a color prediction model on a dataset"),
    "evaluate": ("evaluate", "RMSE, MRE and Delta E 2000 of a model on a dataset split"),
    "predict": ("predict", "predicted painted colors of a capture for a trajectory"),
    "tables": ("tables", "the paper's model comparison (Tables 3, 4, 6, Fig. 13)"),
    "reproduce": ("reproduce", "regenerate every table and figure of the paper"),
    "optimize": ("optimize", "NSGA-II trajectory optimization on predicted color"),
    "score": ("score", "f1 (Eq. 26) and painted-region IoU of a capture against a target"),
}


def _available() -> dict[str, object]:
    mods = {}
    for name, (mod, _) in COMMANDS.items():
        try:
            mods[name] = importlib.import_module(f"spcp.commands.{mod}")
        except ModuleNotFoundError as e:  # a subcommand not built yet
            if e.name != f"spcp.commands.{mod}":
                raise
    return mods


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, object]]:
    parser = argparse.ArgumentParser(
        prog="spcp",
        description="SPCP workbench: spray-painting color prediction and trajectory optimization.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    mods = _available()
    for name, mod in mods.items():
        p = sub.add_parser(name, help=COMMANDS[name][1], description=COMMANDS[name][1])
        mod.add_arguments(p)
    return parser, mods


def main(argv: list[str] | None = None) -> int:
    parser, mods = build_parser()
    args = parser.parse_args(argv)
    if not args.command:
        parser.print_help()
        return 2
    progress.set_enabled(sys.stderr.isatty())
    try:
        rc = mods[args.command].run(args)
    except InputError as e:
        print(f"spcp {args.command}: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"spcp {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
