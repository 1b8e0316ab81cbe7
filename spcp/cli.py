"""The ``spcp`` command. The only place that turns errors into exit codes.

Each subcommand lives in ``spcp/commands/<name>.py`` with two functions:
``add_arguments(parser)`` and ``run(args) -> int | None``. Library code raises
:class:`spcp.errors.InputError` for bad input; here it becomes one line on stderr,
``spcp <command>: <file>: <problem>``, and exit code 2, never a traceback.
"""
from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

from spcp.errors import InputError

#: subcommand name -> (module under spcp.commands, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("simulate", "simulated film thickness (um) at each point of a capture's cloud"),
    "ingest": ("ingest", "build the Eq. 7-13 dataset (Parquet) from capture folders"),
    "booth": ("booth", "write virtual spray booth captures (groups A, B, lure)"),
    "train": ("train", "train a color prediction model on a dataset"),
    "evaluate": ("evaluate", "RMSE, MRE and Delta E 2000 of a model on a dataset split"),
    "predict": ("predict", "predicted painted colors of a capture for a trajectory"),
    "tables": ("tables", "the paper's model comparison (Tables 3, 4, 6, Fig. 13)"),
    "reproduce": ("reproduce", "regenerate every table and figure of the paper"),
    "optimize": ("optimize", "NSGA-II trajectory optimization on predicted color"),
}


def _available() -> list[str]:
    """The subcommands whose module exists, found without importing any of them."""
    return [name for name, (mod, _) in COMMANDS.items()
            if importlib.util.find_spec(f"spcp.commands.{mod}") is not None]


def _command_in(argv: list[str]) -> str | None:
    """The subcommand named in ``argv``: its first argument that is not an option."""
    for arg in argv:
        if not arg.startswith("-"):
            return arg if arg in COMMANDS else None
    return None


def build_parser(argv: list[str] | None = None
                 ) -> tuple[argparse.ArgumentParser, dict[str, object]]:
    """The parser, with the arguments of the subcommand named in ``argv`` only.

    Only that subcommand's module is imported (each imports torch, open3d, matplotlib, pandas
    or dask where it needs them), so ``spcp --help`` and every command start fast. With
    ``argv=None`` every subcommand gets its arguments (all modules imported).
    """
    parser = argparse.ArgumentParser(
        prog="spcp",
        description="SPCP workbench: spray-painting color prediction and trajectory optimization.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    chosen = None if argv is None else _command_in(argv)
    mods: dict[str, object] = {}
    for name in _available():
        p = sub.add_parser(name, help=COMMANDS[name][1], description=COMMANDS[name][1])
        if argv is None or name == chosen:
            mods[name] = importlib.import_module(f"spcp.commands.{COMMANDS[name][0]}")
            mods[name].add_arguments(p)  # type: ignore[attr-defined]
    return parser, mods


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser, mods = build_parser(argv)
    args = parser.parse_args(argv)
    if not args.command:
        parser.print_help()
        return 2
    from spcp import progress  # tqdm: not needed for --help

    progress.set_enabled(sys.stderr.isatty())
    try:
        rc = mods[args.command].run(args)  # type: ignore[attr-defined]
    except InputError as e:
        print(f"spcp {args.command}: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"spcp {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
