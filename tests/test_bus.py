"""``close_session`` over a real router: its flush query travels behind the samples.

A process that publishes a burst and exits must not lose the burst's tail (a replay on
a loaded machine did, before the barrier). The barrier is a query that nobody answers;
what it relies on is checked here: the query goes out through the router, after every
sample published before it, and ``close_session`` returns only once it has.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import zenoh

from uavlink.bus import ZenohOptions, close_session, declare_publisher, zenoh_config


def _client(router: str) -> Any:
    return zenoh.open(zenoh_config(ZenohOptions(swarm="bus", mode="client", connect=(router,))))


def test_close_session_flushes_behind_what_was_published(router: str) -> None:
    events: list[tuple[str, int, float]] = []
    lock = threading.Lock()

    def note(kind: str, index: int) -> None:
        with lock:
            events.append((kind, index, time.monotonic()))

    observer = _client(router)
    try:
        sub = observer.declare_subscriber(
            "bus-test/**", lambda s: note("sample", int(s.payload.to_bytes()[:8]))
        )
        queryable = observer.declare_queryable("uavlink/_flush/**", lambda q: note("query", 0))
        time.sleep(0.3)  # the declarations reach the router
        publisher_session = _client(router)
        pub = declare_publisher(publisher_session, "bus-test/burst")
        for i in range(5000):
            pub.put(b"%08d" % i + b"x" * 200)
        close_session(publisher_session)
        closed_at = time.monotonic()
        assert publisher_session.is_closed()
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            with lock:
                if sum(kind == "sample" for kind, _, _ in events) == 5000:
                    break
            time.sleep(0.05)
        sub.undeclare()
        queryable.undeclare()
    finally:
        observer.close()
    samples = [i for kind, i, _ in events if kind == "sample"]
    queries = [(n, t) for n, (kind, _, t) in enumerate(events) if kind == "query"]
    assert samples == list(range(5000))
    assert len(queries) == 1, queries  # the flush query went out through the router
    position, seen_at = queries[0]
    assert position == 5000  # behind every sample published before it
    assert seen_at <= closed_at  # and close_session waited for it
