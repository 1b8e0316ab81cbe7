"""``spcp reproduce``: stages, stamps, reuse, --force, and the whole chain on tiny sizes."""
from __future__ import annotations

import json
import warnings
from pathlib import Path

import pytest
from fingerprint import fingerprint, machine_key, recorded

from spcp._plumbing.errors import InputError
from spcp.experiments.reproduce import SIZES, reproduce
from spcp.experiments.stages import Sizes, Stage, run_stages


def _toy(calls: list[str], *, fail: str | None = None):
    """Three chained stages that write one file each and record that they ran."""
    def make(name: str, dep: str | None):
        def run(ctx):
            calls.append(name)
            if name == fail:
                (ctx.fresh(name) / "half.txt").write_text("half")
                raise RuntimeError("boom")
            folder = ctx.fresh(name)
            src = (ctx.out / dep / "value.txt").read_text() if dep else ""
            (folder / "value.txt").write_text(src + name)
            return {"value": src + name}
        return Stage(name, f"toy {name}", (f"{name}/value.txt",), (dep,) if dep else (), run)
    return [make("a", None), make("b", "a"), make("c", "b")]


def _stamps(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((out / ".stamps").glob("*.json"))}


def test_stages_run_then_are_reused(tmp_path):
    calls: list[str] = []
    sizes = Sizes("toy")
    r1 = run_stages(tmp_path / "o", _toy(calls), sizes=sizes)
    assert [r.status for r in r1] == ["ran"] * 3 and calls == ["a", "b", "c"]
    assert (tmp_path / "o" / "c" / "value.txt").read_text() == "abc"
    before = _stamps(tmp_path / "o")
    r2 = run_stages(tmp_path / "o", _toy(calls), sizes=sizes)
    assert [r.status for r in r2] == ["reused"] * 3 and calls == ["a", "b", "c"]
    assert _stamps(tmp_path / "o") == before
    assert r2[2].info == {"value": "abc"} and r2[2].built_s == r1[2].built_s


def test_force_options_and_upstream_changes_rerun(tmp_path):
    calls: list[str] = []
    out = tmp_path / "o"
    run_stages(out, _toy(calls), sizes=Sizes("toy"))
    calls.clear()
    run_stages(out, _toy(calls), sizes=Sizes("toy"), force=True)
    assert calls == ["a", "b", "c"]
    calls.clear()
    run_stages(out, _toy(calls), sizes=Sizes("toy"), seed=1)          # options changed
    assert calls == ["a", "b", "c"]
    calls.clear()
    (out / "b" / "value.txt").unlink()                                 # an output went missing
    run_stages(out, _toy(calls), sizes=Sizes("toy"), seed=1)
    assert calls == ["b", "c"]                                         # and what depends on it


def test_failed_stage_leaves_no_stamp_and_is_redone(tmp_path):
    calls: list[str] = []
    out = tmp_path / "o"
    with pytest.raises(RuntimeError, match="boom"):
        run_stages(out, _toy(calls, fail="b"), sizes=Sizes("toy"))
    assert (out / ".stamps" / "a.json").exists() and not (out / ".stamps" / "b.json").exists()
    calls.clear()
    r = run_stages(out, _toy(calls), sizes=Sizes("toy"))
    assert [x.status for x in r] == ["reused", "ran", "ran"]
    assert not (out / "b" / "half.txt").exists()                       # redone from empty


def test_refuses_a_folder_that_is_not_a_reproduce_run(tmp_path, capsys):
    from spcp.cli import main

    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "capture.json").write_text("{}")
    with pytest.raises(InputError, match="not empty"):
        run_stages(mine, _toy([]), sizes=Sizes("toy"))
    assert main(["reproduce", "--out", str(mine), "--quick"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    # the command's capture guard speaks before the stage runner's own check
    assert len(err) == 1 and err[0].startswith("spcp reproduce: ") and "capture folder" in err[0]
    assert sorted(p.name for p in mine.iterdir()) == ["capture.json"]  # nothing written there


def test_a_stage_folder_is_emptied_only_when_its_stage_wrote_everything_in_it(tmp_path):
    """--force (or a changed option) redoes a stage from an empty folder, but a capture or a
    file put into the stage's folder is never removed, nor a file changed since (issue 24)."""
    out = tmp_path / "o"
    run_stages(out, _toy([]), sizes=Sizes("toy"))
    assert json.loads((out / "b" / ".spcp-stage").read_text())["files"]["value.txt"]["size"] == 2
    run_stages(out, _toy([]), sizes=Sizes("toy"), force=True)  # its own files: redone
    for plant, why in ((lambda: (out / "b" / "notes.txt").write_text("mine"), "did not write"),
                       (lambda: (out / "b" / "value.txt").write_text("xy"), "changed"),
                       (lambda: (out / "b" / "cap").mkdir() or
                        (out / "b" / "cap" / "capture.json").write_text("{}"), "capture")):
        run_stages(out, _toy([]), sizes=Sizes("toy"), force=True)
        plant()
        before = {p: p.read_bytes() for p in (out / "b").rglob("*") if p.is_file()}
        with pytest.raises(InputError, match=why):
            run_stages(out, _toy([]), sizes=Sizes("toy"), force=True)
        assert {p: p.read_bytes() for p in (out / "b").rglob("*") if p.is_file()} == before
        for p in [*(out / "b").rglob("*")][::-1]:  # the user moves it away
            if p.name in ("notes.txt", "capture.json"):
                p.unlink()
        if (out / "b" / "cap").exists():
            (out / "b" / "cap").rmdir()
        (out / "b" / "value.txt").write_text("ab")
    # an interrupted stage (no record yet) is redone, a booth capture in it too
    (out / "b" / ".spcp-stage").unlink()
    (out / "b" / "half.txt").write_text("half")
    run_stages(out, _toy([]), sizes=Sizes("toy"), force=True)
    assert not (out / "b" / "half.txt").exists()


def test_unknown_sizes_is_input_error(tmp_path):
    with pytest.raises(InputError, match="unknown sizes"):
        reproduce(tmp_path / "o", sizes="huge")


def test_quick_and_full_cover_the_figures():
    for name in ("quick", "tiny"):
        only = SIZES[name].only["A"]
        assert {"1-9", "1-19", "1-17"} <= set(only)
    assert all(v is None for v in SIZES["full"].only.values())


@pytest.mark.slow
def test_reproduce_tiny_end_to_end_reuse_and_force(tmp_path):
    out = tmp_path / "run"
    first = reproduce(out, sizes="tiny")
    assert all(r.status == "ran" for r in first)
    # same seed, same datasets, weights, fronts, tables and figure pixels as recorded on this
    # kind of machine (tests/fingerprint.py says why per machine, and how to rerecord)
    book = recorded(Path(__file__).parent / "data" / "reproduce_tiny_seed0.json")
    now = fingerprint(out)
    assert book and all(sorted(now) == sorted(fp) for fp in book.values())
    mine = book.get(machine_key())
    if mine is None:
        warnings.warn(f"no fingerprint recorded for {machine_key()!r}: only the same-machine "
                      "rerun is compared (tests/fingerprint.py --record adds it)")
    else:
        assert [k for k in mine if now[k] != mine[k]] == []
    names = [r.name for r in first]
    assert names[:10] == ["booth", "datasets", "compare-A", "compare-B", "tables",
                          "model-lure", "model", "fig11", "fig12", "fig14-15"]
    for rel in ("figures/fig11/fig11.png", "figures/fig12/fig12.png", "figures/lure/fig14.png",
                "figures/lure/fig15.png", "tables/table3.md", "tables/table4.md",
                "tables/table6.md", "tables/fig13.png", "models/spcp-ann/model.json",
                "models/lure/model.json"):
        assert (out / rel).is_file(), rel
    readme = (out / "README.md").read_text(encoding="utf-8")
    page = (out / "index.html").read_text(encoding="utf-8")
    labels = ["Fig. 11", "Fig. 12", "Table 3", "Fig. 13", "Table 4", "Table 6", "Fig. 14",
              "Fig. 15"]
    if "optimize" in names:
        labels += ["Fig. 16", "Fig. 17", "Fig. 18"]
    pos = [readme.index(f"## {label}:") for label in labels]
    assert pos == sorted(pos)                                  # in the paper's order
    for label in labels:
        assert f"<h2>{label}:" in page
    # every image the index shows exists
    for line in readme.splitlines():
        if line.startswith("!["):
            assert (out / line.split("](")[1].split(")")[0]).is_file(), line
    stamps = _stamps(out)
    assert set(stamps) == {f"{n}.json" for n in names}
    assert json.loads(stamps["booth.json"])["options"]["sizes"]["name"] == "tiny"

    second = reproduce(out, sizes="tiny")
    assert all(r.status == "reused" for r in second)
    assert _stamps(out) == stamps

    third = reproduce(out, sizes="tiny", force=True)
    assert all(r.status == "ran" for r in third)
    after = _stamps(out)
    assert all(after[k] != stamps[k] for k in stamps)
    # same seed, same numbers (timings aside), bit for bit on any machine
    for a, b in zip(first, third):
        assert _untimed(a.info) == _untimed(b.info), a.name
    again = fingerprint(out)
    assert [k for k in now if again[k] != now[k]] == []


def _untimed(d):
    if isinstance(d, dict):
        return {k: _untimed(v) for k, v in d.items()
                if not any(t in k for t in ("seconds", "wall_s", "_per_s", "setup_s"))}
    if isinstance(d, list):
        return [_untimed(v) for v in d]
    return d


def test_select_pulls_in_dependencies():
    from spcp.experiments.reproduce import stages
    from spcp.experiments.stages import select

    chain = stages()
    assert [s.name for s in select(chain, ["fig11"])] == ["booth", "datasets", "compare-A",
                                                          "fig11"]
    assert [s.name for s in select(chain, ["fig14-15"])] == ["booth", "datasets", "model-lure",
                                                             "fig14-15"]
    with pytest.raises(InputError, match="unknown stage"):
        select(chain, ["fig99"])
