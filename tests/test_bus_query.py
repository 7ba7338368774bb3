"""Queries with replies on both transports (flightstack.bus.query): answered at once or later from
another thread, a timeout, nobody serving, the declared types enforced."""

from __future__ import annotations

import threading
import time

import pytest

from flightstack.bus import InProcessBus, free_endpoint
from flightstack.bus.query import NoResponderError, QueryTimeoutError, ask, serve
from flightstack.msg import messages as m
from flightstack.msg.topics import PARAM_GET, VEHICLE_COMMAND


@pytest.fixture(params=["inprocess", "zenoh"])
def pair(request):
    """(server bus, client bus)."""
    if request.param == "inprocess":
        bus = InProcessBus()
        yield bus, bus
        bus.close()
        return
    from flightstack.bus import ZenohBus

    ep = free_endpoint()
    a = ZenohBus(listen=[ep])
    b = ZenohBus(connect=[ep])
    assert b.wait_connected(1, 5.0)
    yield a, b
    b.close()
    a.close()


def _wait_served(client, name: str, timeout: float = 5.0) -> None:
    """Zenoh declares a queryable to its peers asynchronously."""
    end = time.monotonic() + timeout
    while True:
        try:
            ask(client, name, m.VehicleCommandRequest(op=m.VehicleCommandOp.HOLD), 0.5)
            return
        except NoResponderError:
            if time.monotonic() > end:
                raise
            time.sleep(0.05)


def test_a_query_answered_later_from_another_thread(pair) -> None:
    server, client = pair
    held = []

    def on_query(q) -> None:
        if q.request.op == m.VehicleCommandOp.HOLD:  # the probe: at once
            q.reply(m.CommandReply(ok=True))
            return
        held.append(q)  # answered by the thread below
        threading.Timer(0.05, lambda: q.reply(m.CommandReply(t=2.0, ok=True, reason="late"))).start()

    with serve(server, VEHICLE_COMMAND, on_query):
        _wait_served(client, VEHICLE_COMMAND)
        t0 = time.monotonic()
        r = ask(client, VEHICLE_COMMAND, m.VehicleCommandRequest(op=m.VehicleCommandOp.LAND), 2.0)
        assert isinstance(r, m.CommandReply) and r.ok and r.reason == "late" and r.t == 2.0
        assert 0.04 < time.monotonic() - t0 < 1.5 and len(held) == 1


def test_a_query_not_answered_times_out_and_a_late_reply_is_harmless(pair) -> None:
    server, client = pair
    held = []
    with serve(server, VEHICLE_COMMAND, held.append):
        end = time.monotonic() + 5.0
        while True:
            t0 = time.monotonic()
            try:
                ask(client, VEHICLE_COMMAND, m.VehicleCommandRequest(op=m.VehicleCommandOp.ARM), 0.3)
            except QueryTimeoutError:
                break
            except NoResponderError:  # zenoh: the queryable not yet known to the client
                assert time.monotonic() < end
                time.sleep(0.05)
        assert 0.25 < time.monotonic() - t0 < 1.5
        assert held and held[-1].expired(0.2) and not held[-1].expired(0.0)
        held[-1].reply(m.CommandReply(ok=True))  # nobody waits any more: dropped


def test_nobody_serving_is_a_no_responder_error_at_once(pair) -> None:
    _, client = pair
    t0 = time.monotonic()
    with pytest.raises(NoResponderError):
        ask(client, PARAM_GET, m.ParamRequest(op=m.ParamOp.GET, name="X"), 2.0)
    assert time.monotonic() - t0 < 1.0


def test_the_declared_types_are_enforced() -> None:
    bus = InProcessBus()
    with pytest.raises(TypeError):
        ask(bus, PARAM_GET, m.VehicleCommandRequest(), 1.0)
    with pytest.raises(KeyError):
        ask(bus, "no/such/query", m.ParamRequest(), 1.0)
    held = []
    serve(bus, PARAM_GET, held.append)
    with pytest.raises(QueryTimeoutError):
        ask(bus, PARAM_GET, m.ParamRequest(), 0.1)
    with pytest.raises(TypeError):
        held[0].reply(m.CommandReply())  # param/get replies a ParamReply
    bus.close()


def test_every_query_message_round_trips(pair) -> None:
    import numpy as np
    from random_messages import random_message

    from flightstack.msg import messages_equal
    from flightstack.msg.topics import QUERIES

    server, client = pair
    rng = np.random.default_rng(5)
    for name, q in QUERIES.items():
        got = []

        req, reply = random_message(q.request, rng), random_message(q.reply, rng)

        def on_query(query, got=got, reply=reply) -> None:
            got.append(query.request)
            query.reply(reply)

        with serve(server, name, on_query):
            end = time.monotonic() + 5.0
            while True:
                try:
                    rep = ask(client, name, req, 2.0)
                    break
                except NoResponderError:
                    assert time.monotonic() < end
                    time.sleep(0.05)
        assert messages_equal(got[-1], req) and messages_equal(rep, reply), name
