"""Stages that are reused when finished: the one caching scheme of the project's long runs.

A run is a chain of :class:`Stage` s, each writing its own part of an output folder. A stage is
finished when its outputs exist and its stamp file ``out/.stamps/<stage>.json`` records the same
options (sizes, seed, version) and the same upstream runs; a rerun reuses finished stages and
redoes the rest (``force=True`` redoes everything). Every file is written atomically and the
stamp last, so an interrupted stage is never taken for a finished one: the next run redoes it.
``spcp reproduce`` (:mod:`spcp.experiments.reproduce`) orders the paper's stages; the model
comparison (:mod:`spcp.experiments.comparison`) reuses its booth captures the same way.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

from spcp import __version__
from spcp._plumbing.errors import InputError
from spcp._plumbing.fileio import write_text
from spcp._plumbing.jsonable import jsonable
from spcp._plumbing.progress import pbar
from spcp._plumbing.runs import file_record

STAMPS = ".stamps"
#: a stage folder's record of the files its stage wrote (written when the stage finishes)
STAGE_MARKER = ".spcp-stage"


@dataclass(frozen=True)
class Sizes:
    """How much work each stage does.

    Attributes:
        name: "full", "quick" or "tiny" (tests).
        points: per booth group, points per capture (missing or None: the booth's default).
        only: per booth group, the capture ids to write (missing or None: the whole protocol).
        epochs: network epochs (None: the comparison's default for the mode).
        quick: passed on to the model comparison and the optimization (their reduced mode).
        optimize: overrides of ``run_lure_case``'s ``pop_size``, ``n_gen``, ``n_points``.
    """

    name: str
    points: dict[str, int | None] = field(default_factory=dict)
    only: dict[str, tuple[str, ...] | None] = field(default_factory=dict)
    epochs: int | None = None
    quick: bool = False
    optimize: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True)
class Stage:
    """One step of the run.

    Attributes:
        name: stamp name, also used in progress and logs.
        title: what the stage does, for the log.
        outputs: paths relative to ``out`` that must exist for the stage to count as finished.
        deps: names of the stages whose outputs it reads.
        run: ``run(ctx) -> dict`` does the work; the dict (JSON-able) is kept in the stamp and
            may hold ``entries`` for the index (see :func:`write_index`).
    """

    name: str
    title: str
    outputs: tuple[str, ...]
    deps: tuple[str, ...]
    run: Callable[["Context"], dict]


@dataclass
class Context:
    """What a stage's ``run`` sees: the output folder, the sizes and the seed."""

    out: Path
    sizes: Sizes
    seed: int
    infos: dict[str, dict] = field(default_factory=dict)
    made: list[Path] = field(default_factory=list)

    def fresh(self, rel: str) -> Path:
        """``out/rel`` emptied and created, for a stage that is about to (re)write it.

        A stage's folder counts only once its stamp is written (after the stage returns), so
        an interrupted stage is found unfinished and redone from an empty folder. It is
        emptied only when it holds nothing but what a stage wrote (:func:`stage_foreign`).

        Raises:
            InputError: the folder holds a file its stage did not write, or one changed since.
        """
        target = self.out / rel
        if target.is_dir():
            why = stage_foreign(target)
            if why is not None:
                raise InputError(target, why)
            shutil.rmtree(target)
        elif target.exists():
            raise InputError(target, "is a file where a stage writes a folder; move it")
        target.mkdir(parents=True)
        self.made.append(target)
        return target

    def record_made(self) -> None:
        """Write each folder's record of what its stage wrote (:data:`STAGE_MARKER`), once the
        stage has finished."""
        for folder in self.made:
            if folder.is_dir():
                write_text(folder / STAGE_MARKER, json.dumps(
                    {"format": "spcp-stage/1", "files": _records(folder)}, indent=1,
                    sort_keys=True) + "\n")
        self.made.clear()


def _records(folder: Path) -> dict[str, dict]:
    """Every regular file under ``folder`` (a command's own run markers included) but the
    stage records -> :func:`spcp._plumbing.runs.file_record`, ``/``-separated paths."""
    out = {}
    for dirpath, _, filenames in os.walk(folder):
        for name in filenames:
            p = Path(dirpath) / name
            if name != STAGE_MARKER and p.is_file() and not p.is_symlink():
                out[p.relative_to(folder).as_posix()] = file_record(p)
    return dict(sorted(out.items()))


def _recorded(folder: Path) -> dict[str, dict] | None:
    try:
        d = json.loads((folder / STAGE_MARKER).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    files = d.get("files") if isinstance(d, dict) else None
    return files if isinstance(files, dict) else None


def stage_foreign(folder: str | os.PathLike) -> str | None:
    """Why a stage folder may not be emptied, or None when it may.

    With its record (:data:`STAGE_MARKER`, and those of stage folders inside it) every file
    must be one its stage wrote, unchanged. Without one (a stage that was interrupted, or a
    run of an older version) it may hold no capture that is not a booth capture (a capture
    folder without ``truth.npz``): reproduce writes only booth captures, and a capture is
    never removed.
    """
    root = Path(folder)
    records: dict[str, dict] = {}
    marked = False
    for dirpath, dirnames, filenames in os.walk(root):
        d = Path(dirpath)
        if STAGE_MARKER in filenames:
            rec = _recorded(d)
            if rec is not None:
                marked = True
                prefix = d.relative_to(root).as_posix()
                records.update({(k if prefix == "." else f"{prefix}/{k}"): v
                                for k, v in rec.items()})
        if "capture.json" in filenames and not (d / "truth.npz").is_file():
            rel = d.relative_to(root).as_posix()
            return (f"holds the capture folder {rel}, which spcp reproduce did not write; a "
                    f"capture is never removed (move it)")
    if not marked:
        return None
    for dirpath, _, filenames in os.walk(root):
        for name in filenames:
            p = Path(dirpath) / name
            rel = p.relative_to(root).as_posix()
            if name == STAGE_MARKER:
                continue
            rec = records.get(rel)
            if rec is None or p.is_symlink() or not p.is_file():
                return f"holds {rel}, which spcp reproduce did not write; move it"
            try:
                same = file_record(p) == rec
            except OSError as e:
                return f"cannot read {rel} ({(e.strerror or type(e).__name__).lower()})"
            if not same:
                return f"holds {rel}, changed since spcp reproduce wrote it; move it"
    return None


@dataclass(frozen=True)
class StageReport:
    """How one stage went: ``reused`` or ``ran``, the seconds it took this time (0 when reused),
    its info, and the seconds it took and the time it finished when it was built."""

    name: str
    status: str
    seconds: float
    info: dict
    built_s: float = 0.0
    finished: str = ""


def _claim(out: Path) -> None:
    """Refuse an existing folder that holds other things than an earlier reproduce run."""
    if out.exists() and not out.is_dir():
        raise InputError(out, "exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not (out / STAMPS).is_dir():
        raise InputError(out, "is not empty and holds no earlier 'spcp reproduce' run; "
                         "name a new or empty folder")
    (out / STAMPS).mkdir(parents=True, exist_ok=True)


def _read_stamp(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def run_stages(out: str | os.PathLike, stages: list[Stage], *, sizes: Sizes, seed: int = 0,
               force: bool = False, log: Callable[[str], None] | None = None
               ) -> list[StageReport]:
    """Run the stages in order, reusing the finished ones.

    Args:
        out: output folder; created if missing. A non-empty folder that is not an earlier run
            is refused (InputError), so nobody's files get replaced.
        stages: in dependency order.
        sizes, seed: recorded in every stamp; a change reruns the stages.
        force: rerun every stage.
        log: called with one line per stage (e.g. ``print``).
    Returns:
        One :class:`StageReport` per stage.
    """
    out = Path(out)
    _claim(out)
    # through JSON, so that it compares equal to a stamp read back (tuples become lists)
    options = json.loads(json.dumps({"sizes": asdict(sizes), "seed": int(seed),
                                     "version": version()}))
    ctx = Context(out, sizes, int(seed))
    run_ids: dict[str, str] = {}
    reports = []
    bar = pbar(stages, total=len(stages), desc="reproduce")
    for stage in bar:
        bar.set_postfix_str(stage.name)
        stamp_path = out / STAMPS / f"{stage.name}.json"
        deps = {d: run_ids[d] for d in stage.deps}
        stamp = _read_stamp(stamp_path)
        fresh = (not force and stamp is not None and stamp.get("options") == options
                 and stamp.get("deps") == deps
                 and all((out / o).exists() for o in stage.outputs))
        if fresh:
            assert stamp is not None
            status, seconds, info = "reused", 0.0, stamp.get("info", {})
        else:
            stamp_path.unlink(missing_ok=True)
            t0 = time.perf_counter()
            # as a reused stage would see it: read back from JSON
            info = json.loads(json.dumps(stage.run(ctx) or {}, default=jsonable))
            seconds = time.perf_counter() - t0
            missing = [o for o in stage.outputs if not (out / o).exists()]
            if missing:
                raise RuntimeError(f"stage {stage.name} did not write {missing}")
            ctx.record_made()
            stamp = {"stage": stage.name, "options": options, "deps": deps, "info": info,
                     "seconds": round(seconds, 3),
                     "finished": time.strftime("%Y-%m-%dT%H:%M:%S")}
            # unique per run (not per content): what reads this stage's outputs reruns after
            # it, even when the stage wrote the same things again
            stamp["run_id"] = hashlib.sha256(
                json.dumps(stamp, sort_keys=True, default=str).encode()
                + os.urandom(16)).hexdigest()[:16]
            write_text(stamp_path, json.dumps(stamp, indent=1, sort_keys=True))
            status = "ran"
        run_ids[stage.name] = stamp["run_id"]
        ctx.infos[stage.name] = info
        reports.append(StageReport(stage.name, status, seconds, info,
                                   float(stamp.get("seconds", 0.0)), stamp.get("finished", "")))
        if log is not None:
            log(f"{stage.name:<12} {status:<6} {seconds:7.1f} s  {stage.title}")
    return reports


def version() -> str:
    """The spcp version recorded in every stamp."""
    return __version__


def select(chain: list[Stage], names: list[str] | tuple[str, ...] | None) -> list[Stage]:
    """The named stages and every stage they depend on, in chain order (None: all)."""
    if names is None:
        return list(chain)
    by_name = {st.name: st for st in chain}
    unknown = [n for n in names if n not in by_name]
    if unknown:
        raise InputError("stages", f"unknown stage(s) {', '.join(unknown)} "
                                   f"(known: {', '.join(by_name)})")
    wanted, todo = set(), list(names)
    while todo:
        n = todo.pop()
        if n not in wanted:
            wanted.add(n)
            todo += by_name[n].deps
    return [st for st in chain if st.name in wanted]
