"""The bus: one publish/subscribe API over two transports (in process and eclipse-zenoh).

``Bus.publish(topic, msg)``, ``Bus.subscribe(topic, callback) -> Subscription``,
``Bus.mailbox(topic).wait_for(predicate, timeout)`` for lockstep, ``Bus.close()``,
``bus.stats[topic]`` counters. Topics and message types: :mod:`flightstack.msg.topics`.
"""

from flightstack.bus.core import (
    DEFAULT_VEHICLE,
    KEY_PREFIX,
    Bus,
    BusClosedError,
    BusStats,
    Mailbox,
    Poller,
    Subscription,
    TopicStats,
    match_topic,
    topic_key,
)
from flightstack.bus.inprocess import InProcessBus
from flightstack.bus.net import free_endpoint, free_port

__all__ = [
    "DEFAULT_VEHICLE", "KEY_PREFIX", "Bus", "BusClosedError", "BusStats", "Mailbox", "Poller", "Subscription",
    "TopicStats", "match_topic", "topic_key", "InProcessBus", "free_endpoint", "free_port",
    "ZenohBus", "ZenohRouter", "run_router", "zenoh_config",
]


def __getattr__(name: str):  # zenoh is imported only when a zenoh part is used
    if name in ("ZenohBus", "zenoh_config"):
        from flightstack.bus import zenoh_bus

        return getattr(zenoh_bus, name)
    if name in ("ZenohRouter", "run_router"):
        from flightstack.bus import router

        return getattr(router, name)
    raise AttributeError(f"module 'flightstack.bus' has no attribute {name!r}")
