"""Group C: spot sprays on the 24 ColorChecker bases, and its held-out design."""
from __future__ import annotations

import numpy as np

from spcp.booth import protocols, spectra


def test_table_c_covers_every_base_with_three_paints():
    t = protocols.table_c()
    assert len(t) == 24 * protocols.C_PER_BASE
    assert list(t["id"]) == [f"3-{i}" for i in range(1, 73)]
    assert set(t["base"]) == set(spectra.chart_patches(spectra.BASE_CHART))
    for base, g in t.groupby("base"):
        assert len(set(g["paint"])) == 3 and set(g["paint"]) <= set(protocols.C_PAINTS)
        # the paint left out is the one closest to the base color
        rgb = spectra.reflectance_to_srgb(spectra.base_coat(base))
        left = (set(protocols.C_PAINTS) - set(g["paint"])).pop()
        d = {p: np.linalg.norm(spectra.reflectance_to_srgb(spectra.paint_masstone(p)) - rgb)
             for p in protocols.C_PAINTS}
        assert d[left] == min(d.values())
    steps = protocols.steps("C")
    assert [s.id for s in steps] == list(t["id"]) and all(s.coat == s.base for s in steps)


def test_c_held_out_design_is_disjoint_and_complete():
    t = protocols.table_c().set_index("id")
    roles = {r: set(protocols.c_split(r)) for r in (
        "train", "test-captures", "test-bases", "test-bases-train", "validation-captures",
        "validation-bases", "validation-bases-train")}
    every = set().union(*roles.values())
    assert every == set(t.index)
    assert sum(len(v) for v in roles.values()) == len(t)         # each capture in one role
    a_bases = {"red", "green", "blue", "white 9.5 (.05 D)"}
    held = set(protocols.C_TEST_BASES) | set(protocols.C_VALIDATION_BASES)
    assert not held & a_bases and len(held) == 10
    assert not set(t.loc[sorted(roles["train"]), "base"]) & held
    for r in ("test-captures", "validation-captures"):      # held-out captures of seen bases
        bases = set(t.loc[sorted(roles[r]), "base"])
        assert not bases & held and bases <= set(t.loc[sorted(roles["train"]), "base"])
    assert set(t.loc[sorted(roles["test-bases"]), "base"]) == set(protocols.C_TEST_BASES)
