"""The ``spcp`` command. The only place that turns errors into exit codes.

Each subcommand lives in ``spcp/commands/<name>.py`` with two functions:
``add_arguments(parser)`` and ``run(args) -> int | None``. Library code raises
:class:`spcp._plumbing.errors.InputError` for bad input; here it becomes one line on stderr,
``spcp <command>: <file>: <problem>``, and exit code 2, never a traceback.
"""
from __future__ import annotations

# Ctrl-C must give one line and exit 130 from the first instant, imports included: the handler
# goes in before anything heavy is imported. While modules load nothing has been written, so
# it exits at once; once main() runs it raises KeyboardInterrupt, so that atomic writes
# remove their temporary files on the way out. A second Ctrl-C is ignored while that cleanup
# runs (it would cut the cleanup short and leave a temporary file); a third exits at once.
import os
import signal
import sys
from types import ModuleType

_INTERRUPTED = 0      # Ctrl-Cs received
_IN_MAIN = False
_AS_PROGRAM = False   # the handler is installed: run as `spcp` or `python -m spcp.cli`


def _on_sigint(signum, frame):  # noqa: ARG001
    global _INTERRUPTED
    _INTERRUPTED += 1
    if not _IN_MAIN or _INTERRUPTED >= 3:
        os.write(2, b"spcp: interrupted\n")
        os._exit(130)
    if _INTERRUPTED == 1:
        raise KeyboardInterrupt


if __name__ == "__main__" or os.path.basename(sys.argv[0]) == "spcp":  # run as a program
    try:
        signal.signal(signal.SIGINT, _on_sigint)
        _AS_PROGRAM = True
    except ValueError:  # not the main thread (imported by a test runner's worker)
        pass

import argparse  # noqa: E402
import contextlib  # noqa: E402
import importlib  # noqa: E402
from pathlib import Path  # noqa: E402

from spcp._plumbing.errors import InputError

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
    "export": ("export", "a robot program (ABB RAPID, KUKA KRL, CSV/JSON) of a trajectory"),
}


class _UsageError(Exception):
    """A bad command line, in argparse's words (one line, not argparse's usage block)."""

    def __init__(self, prog: str, message: str):
        super().__init__(message)
        self.prog = prog


class _Parser(argparse.ArgumentParser):
    """argparse, with a bad command line reported as one line ``<prog>: <problem> (see
    <prog> --help)`` and exit code 2, as every other bad input is."""

    def error(self, message: str):  # type: ignore[override]
        raise _UsageError(self.prog, message)


def _command_in(argv: list[str]) -> str | None:
    """The subcommand named in ``argv``: its first argument that is not an option."""
    for arg in argv:
        if not arg.startswith("-"):
            return arg if arg in COMMANDS else None
    return None


def build_parser(argv: list[str] | None = None
                 ) -> tuple[argparse.ArgumentParser, dict[str, ModuleType]]:
    """The parser, with the arguments of the subcommand named in ``argv`` only.

    Only that subcommand's module is imported (each imports torch, open3d, matplotlib, pandas
    or dask where it needs them), so ``spcp --help`` and every command start fast. With
    ``argv=None`` every subcommand's module is imported and gets its arguments. A missing or
    broken command module is an error, never a skipped command.
    """
    parser = _Parser(
        prog="spcp",
        description="SPCP workbench: spray-painting color prediction and trajectory optimization.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    chosen = None if argv is None else _command_in(argv)
    mods: dict[str, ModuleType] = {}
    for name, (mod, _) in COMMANDS.items():
        p = sub.add_parser(name, help=COMMANDS[name][1], description=COMMANDS[name][1])
        if argv is None or name == chosen:
            mods[name] = importlib.import_module(f"spcp.commands.{mod}")
            mods[name].add_arguments(p)
    return parser, mods


def _one_line(text: str) -> str:
    from spcp._plumbing.validate import clean

    return clean(text)


def _os_problem(e: OSError) -> str:
    """``<file>: <problem>`` of an OSError the library did not turn into an InputError
    (a full disk, a read-only or unreadable folder)."""
    where = e.filename if e.filename is not None else None
    what = e.strerror or str(e) or type(e).__name__
    return f"{where}: {what.lower()}" if where else what.lower()


def _missing(path: str | None) -> list[Path]:
    """``path`` and its parents that do not exist yet, deepest first."""
    if not path:
        return []
    out = []
    p = Path(os.path.abspath(path))
    while not os.path.lexists(p) and p.parent != p:
        out.append(p)
        p = p.parent
    return out


def _remove_left_empty(folders: list[Path]) -> None:
    """After a failure: remove the folders of ``--out`` the run created and left empty."""
    for d in folders:  # deepest first
        if os.path.lexists(d) and (d.is_symlink() or not d.is_dir()):
            break      # a file was written there: not a leftover
        try:
            d.rmdir()
        except FileNotFoundError:
            continue
        except OSError:
            break


def main(argv: list[str] | None = None) -> int:
    """Run ``spcp`` with ``argv`` (default ``sys.argv[1:]``); returns the exit code.

    Run as the program (the installed ``spcp`` script or ``python -m spcp.cli``), an
    interrupted run ends here with os._exit(130): the exit handlers of a half-imported
    extension (open3d's) could otherwise turn 130 into 1.
    """
    code = _main(argv)
    if _AS_PROGRAM and _INTERRUPTED:
        with contextlib.suppress(Exception):
            sys.stdout.flush()
            sys.stderr.flush()
        os._exit(code)
    return code


def _main(argv: list[str] | None) -> int:
    global _IN_MAIN
    _IN_MAIN = True
    name = "spcp"
    flags: dict[str, str] = {}
    argv = sys.argv[1:] if argv is None else list(argv)
    created: list[Path] = []
    rc: int | None = 2
    try:
        parser, mods = build_parser(argv)
        args = parser.parse_args(argv)
        if not args.command:
            parser.print_help()
            return 2
        name = f"spcp {args.command}"
        from spcp._plumbing import notices, progress
        from spcp._plumbing.locks import command_lock

        progress.set_enabled(sys.stderr.isatty())
        flags = getattr(mods[args.command], "FLAGS", {})
        notices.set_sink(lambda line: print(f"{name}: note: {line}", file=sys.stderr,
                                            flush=True))
        out = getattr(args, "out", None)
        created = _missing(out)
        with command_lock(out):  # one writer per output
            rc = mods[args.command].run(args)
    except InputError as e:
        # the library names its parameters; the command's FLAGS table names their flags
        print(f"{name}: {_one_line(str(e.naming(flags)))}", file=sys.stderr)
        return 2
    except _UsageError as e:
        print(f"{e.prog}: {_one_line(str(e))} (see {e.prog} --help)", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{name}: interrupted", file=sys.stderr)
        return 130
    except SystemExit:
        raise
    except BaseException as e:
        if _INTERRUPTED:  # an import cut short by Ctrl-C fails with ImportError and the like
            print(f"{name}: interrupted", file=sys.stderr)
            return 130
        if isinstance(e, OSError):
            print(f"{name}: {_one_line(_os_problem(e))}", file=sys.stderr)
            return 2
        if isinstance(e, (MemoryError, RecursionError)):
            print(f"{name}: out of memory or recursion ({type(e).__name__}); the input asks "
                  f"for more than this machine can give", file=sys.stderr)
            return 2
        raise
    finally:
        if rc not in (0, None):
            _remove_left_empty(created)
        if "spcp._plumbing.notices" in sys.modules:
            sys.modules["spcp._plumbing.notices"].set_sink(None)
        _IN_MAIN = False
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
