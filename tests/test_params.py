"""ParamStore: the stack's real parameters, ranges, types, validators and callbacks; each declared
once, the gains' dataclasses built from the declarations, and docs/parameters.md generated from them."""

from __future__ import annotations

import dataclasses
import math

import pytest

from flightstack import paramtable
from flightstack.commander import CommanderParams, params_from_store
from flightstack.control.gains import GAIN_PARAMS, Gains, GainsError, gains_from_dict, load_gains
from flightstack.params import (
    INT32,
    REAL32,
    ParamDef,
    ParamStore,
    params_dataclass,
)
from flightstack.paramtable import build_param_store, gains_from_store


@pytest.fixture
def store() -> ParamStore:
    return build_param_store()


def test_seeded_with_the_stacks_gains_and_commander_params(store: ParamStore) -> None:
    G = load_gains()
    C = CommanderParams()
    assert store["TRI_KX"] == G.pose.K_x and store["TRI_KR"] == G.pose.K_R
    assert store["TRI_KQ"] == G.vectoring.k_q and store["TRI_GAMMA"] == G.vectoring.gamma
    assert store["TRI_VEC_HZ"] == G.rates.vectoring_hz and store["TRI_POSE_HZ"] == G.rates.pose_hz
    assert store["TRI_INT_EN"] == int(G.integral.enabled)
    assert store["COM_DL_LOSS_T"] == C.COM_DL_LOSS_T == 10.0
    assert store["COM_OF_LOSS_T"] == C.COM_OF_LOSS_T
    for name in (
        "COM_DISARM_LAND",
        "MIS_TAKEOFF_ALT",
        "MPC_XY_VEL_MAX",
        "MPC_XY_CRUISE",
        "MPC_Z_V_AUTO_UP",
        "MPC_Z_V_AUTO_DN",
        "GF_MAX_HOR_DIST",
        "GF_MAX_VER_DIST",
        "NAV_ACC_RAD",
        "TRI_KV",
        "TRI_KOMEGA",
        "TRI_ZETA",
        "TRI_KW",
    ):
        assert name in store
    assert all(len(n) <= 16 for n in store.names())
    assert store.definition("TRI_INT_EN").ptype == INT32 and store.definition("TRI_KX").ptype == REAL32
    # the store round-trips into the stack's dataclasses
    assert gains_from_store(store) == G
    assert params_from_store(store) == C


def test_out_of_range_nan_and_non_integer_are_refused_keeping_the_old_value(store: ParamStore) -> None:
    old = store["TRI_KX"]
    ok, why = store.set("TRI_KX", 1e9)
    assert not ok and "TRI_KX" in why and "outside" in why and store["TRI_KX"] == old
    for bad in (math.nan, math.inf, "x"):
        ok, why = store.set("TRI_KX", bad)
        assert not ok and store["TRI_KX"] == old
    ok, why = store.set("TRI_INT_EN", 0.5)
    assert not ok and "integer" in why and store["TRI_INT_EN"] == 1
    ok, why = store.set("NO_SUCH", 1.0)
    assert not ok and "unknown" in why


def test_cross_check_of_the_gains_refuses_a_rate_that_does_not_divide(store: ParamStore) -> None:
    ok, why = store.set("TRI_POSE_HZ", 600.0)  # 2000 / 600 is not whole
    assert not ok and "multiple" in why and store["TRI_POSE_HZ"] == 500.0
    assert store.set("TRI_POSE_HZ", 400.0) == (True, "")


def test_callbacks_index_and_reset(store: ParamStore) -> None:
    seen = []
    store.on_change(lambda n, old, new: seen.append((n, old, new)), "TRI_KX")
    store.on_change(lambda n, old, new: seen.append(("any", n)))
    assert store.set("TRI_KX", 50.0) == (True, "")
    assert ("TRI_KX", 106.97, 50.0) in seen and ("any", "TRI_KX") in seen
    i = store.index("TRI_KX")
    assert store.by_index(i) == ("TRI_KX", 50.0)
    with pytest.raises(IndexError):
        store.by_index(len(store))
    store.reset("TRI_KX")
    assert store["TRI_KX"] == 106.97


def test_definitions_are_checked() -> None:
    with pytest.raises(ValueError):
        ParamDef("A_NAME_LONGER_THAN_16", REAL32, 0, 0, 1)
    with pytest.raises(ValueError):
        ParamDef("X", REAL32, 2, 0, 1)
    s = ParamStore([ParamDef("X", INT32, 1, 0, 3)])
    with pytest.raises(ValueError):
        s.define(ParamDef("X", INT32, 1, 0, 3))


# --- one declaration per parameter ------------------------------------------------------------------


def test_every_gain_field_is_filled_by_exactly_one_declaration() -> None:
    filled = [(d.group, d.field) for d in GAIN_PARAMS]
    assert len(filled) == len(set(filled))
    fields = [(s.name, f.name) for s in dataclasses.fields(Gains)
              for f in dataclasses.fields(s.default_factory)]
    assert sorted(filled) == sorted(fields)
    G = Gains()
    for d in GAIN_PARAMS:  # the dataclasses' defaults are the declarations' (bit for bit)
        v = getattr(getattr(G, d.group), d.field)
        assert v == d.default and type(v) is (float if d.ptype == REAL32 else bool), d.name
        section = {f.name: f for f in dataclasses.fields(getattr(G, d.group))}
        assert section[d.field].metadata["param"] is d


def test_every_declaration_is_in_the_store_once_and_grouped_by_its_module() -> None:
    decls = paramtable.declarations()
    names = [d.name for _, defs in decls for d in defs]
    assert len(names) == len(set(names))
    assert build_param_store().names() == names
    modules = [m for m, _ in decls]
    assert "flightstack.control.gains" in modules and "flightstack.control.integral" in modules
    assert {d.name for d in GAIN_PARAMS} <= set(names)


def test_the_store_seeds_the_gains_it_is_given_and_refuses_one_outside_its_range() -> None:
    G = gains_from_dict({"pose": {"K_R": 55.0}, "integral": {"enabled": False}})
    store = build_param_store(G)
    assert store["TRI_KR"] == 55.0 and store.definition("TRI_KR").default == 55.0
    assert store["TRI_INT_EN"] == 0 and type(store["TRI_INT_EN"]) is int
    assert gains_from_store(store) == G
    bad = dataclasses.replace(Gains(), pose=dataclasses.replace(Gains().pose, K_R=1e6))
    with pytest.raises(ValueError, match="TRI_KR"):
        build_param_store(bad)


def test_gains_from_dict_checks_the_declared_range_and_names_the_parameter() -> None:
    with pytest.raises(GainsError, match=r"pose\.K_x: must be positive and finite, within \[0\.1, 2000\] "
                                         r"1/s\^2 \(TRI_KX\), got 5000"):
        gains_from_dict({"pose": {"K_x": 5000.0}})
    with pytest.raises(GainsError, match=r"vectoring\.delay_comp: must be finite, within \[0, 0\.005\] s"):
        gains_from_dict({"vectoring": {"delay_comp": 0.01}})
    assert gains_from_dict({"pose": {"K_x": 2000}}).pose.K_x == 2000.0  # the bound itself, an int taken


def test_a_gains_file_overrides_only_what_it_names(tmp_path) -> None:
    f = tmp_path / "tuning.toml"
    f.write_text("[pose]\nK_R = 50.0\n[integral]\nenabled = false\n")
    g = load_gains(f)
    assert g.pose.K_R == 50.0 and not g.integral.enabled
    assert dataclasses.replace(g, pose=Gains().pose, integral=Gains().integral) == load_gains() == Gains()


def test_params_dataclass_types_and_refusals() -> None:
    defs = [ParamDef("A_X", REAL32, 1.5, 0, 2, field="x"), ParamDef("A_ON", INT32, 1, 0, 1, field="on"),
            ParamDef("A_N", INT32, 3, 0, 5, field="n")]
    C = params_dataclass("C", defs, "doc", __name__)
    c = C()
    assert (c.x, c.on, c.n) == (1.5, True, 3) and type(c.on) is bool and type(c.n) is int
    assert C.__doc__ == "doc" and C.__module__ == __name__
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.x = 2.0
    with pytest.raises(ValueError, match="A_Y: no field"):
        params_dataclass("D", [ParamDef("A_Y", REAL32, 1, 0, 2)], "doc", __name__)


# --- docs/parameters.md -----------------------------------------------------------------------------


def test_docs_parameters_md_matches_the_declarations() -> None:
    assert paramtable.DOC_PATH.read_text() == paramtable.markdown(), (
        "docs/parameters.md differs from the declarations: run python -m flightstack.paramtable")


def test_the_document_lists_every_parameter_with_its_default_range_and_unit() -> None:
    text = paramtable.markdown()
    store = build_param_store()
    for module, _ in paramtable.declarations():
        assert f"## `{module}`" in text
    for n in store.names():
        d = store.definition(n)
        row = next(line for line in text.splitlines() if line.startswith(f"| `{n}` |"))
        cells = [c.strip() for c in row.strip("|").split(" | ")]
        assert cells[1] == d.ptype and float(cells[2]) == d.default, n
        lo, hi = (float(x) for x in cells[3].split(" .. "))
        assert (lo, hi) == (d.min, d.max) and cells[4] == d.unit, n
    kq = next(line for line in text.splitlines() if line.startswith("| `TRI_KQ` |"))
    assert "| 40000 |" in kq and "Eq. (28a)" in kq


def test_the_generator_checks_and_writes(tmp_path, capsys) -> None:
    out = tmp_path / "parameters.md"
    assert paramtable.main(["--check", "--out", str(out)]) == 1  # missing
    out.write_text(paramtable.markdown().replace("40000", "40001"))
    assert paramtable.main(["--check", "--out", str(out)]) == 1  # a default that moved
    assert "does not match" in capsys.readouterr().err
    assert paramtable.main(["--out", str(out)]) == 0
    assert paramtable.main(["--check", "--out", str(out)]) == 0
    assert out.read_text() == paramtable.markdown()

