"""ParamStore: the stack's real parameters, ranges, types, validators and callbacks."""

from __future__ import annotations

import math

import pytest

from flightstack.commander import CommanderParams
from flightstack.control.gains import load_gains
from flightstack.params import (
    INT32,
    REAL32,
    ParamDef,
    ParamStore,
    build_param_store,
    commander_params_from_store,
    gains_from_store,
)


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
    assert commander_params_from_store(store) == C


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


def test_cross_check_of_gains_toml_refuses_a_rate_that_does_not_divide(store: ParamStore) -> None:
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
