"""A Foxglove WebSocket client for the live Foxglove tests: the ``websockets`` package
speaking the protocol as Foxglove does (advertise, subscribe, binary message frames)."""

from __future__ import annotations

import json
import re
import struct
import time

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

SUBPROTOCOL = "foxglove.sdk.v1"  # what the foxglove-sdk server speaks
MESSAGE_DATA = 0x01  # binary opcode: subscription id (u32), log time (u64 ns), payload


def first_messages(
    url: str, suffixes: list[str], timeout_s: float = 90.0, optional: tuple[str, ...] = ()
) -> tuple[dict[str, dict], dict[str, tuple[int, object]]]:
    """Connect (retrying while the server starts), subscribe to the first advertised
    channel whose topic, after a "/", ends with each suffix, and return the channels and each one's first message
    (log time, decoded JSON). ``optional`` suffixes are subscribed to as well, but not
    waited for (a live run's Log lines come as things happen: none may come after the
    client subscribed), and a server that closes (the run ended) ends the wait."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            ws = connect(url, subprotocols=[SUBPROTOCOL], open_timeout=5)  # type: ignore[list-item]
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)
    channels: dict[str, dict] = {}
    subscribed: dict[int, str] = {}  # subscription id → suffix
    first: dict[str, tuple[int, object]] = {}
    wanted = [*suffixes, *optional]
    with ws:
        assert ws.subprotocol == SUBPROTOCOL
        while not set(suffixes) <= set(first) and time.monotonic() < deadline:
            try:
                frame = ws.recv(timeout=1.0)
            except TimeoutError:
                continue
            except ConnectionClosed:
                break
            if isinstance(frame, str):
                message = json.loads(frame)
                if message.get("op") != "advertise":
                    continue
                subscriptions = []
                for channel in message["channels"]:
                    for suffix in wanted:
                        ends = ("/" + channel["topic"]).endswith(suffix)
                        if ends and suffix not in channels:
                            channels[suffix] = channel
                            sub_id = len(subscribed) + 1
                            subscribed[sub_id] = suffix
                            subscriptions.append({"id": sub_id, "channelId": channel["id"]})
                if subscriptions:
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
            elif frame[0] == MESSAGE_DATA:
                sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
                suffix = subscribed[sub_id]
                if suffix not in first:
                    first[suffix] = (log_time, json.loads(frame[13:]))
                    # Its first is all this client reads of a channel: unsubscribed, so the
                    # fast channels (states, transforms at the tick rate) do not fill the
                    # server's backlog for this connection while a slow one (the scene at
                    # 2 Hz) is still to come; a client starved of CPU on a loaded machine
                    # would have the server drop messages for it (Foxglove's backlog).
                    ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [sub_id]}))
    return channels, first


def check_served(channels: dict[str, dict], first: dict[str, tuple[int, object]]) -> None:
    state = first["/vehicle/1/state"][1]
    assert isinstance(state, dict) and state["sysid"] == 1
    assert len(state["p"]) == 3 and len(state["v"]) == 3
    assert channels["/vehicle/1/state"]["schemaName"] == "uavlink.State"
    assert json.loads(channels["/vehicle/1/state"]["schema"])["title"] == "State"
    tf = first["/foxglove/tf"][1]
    assert isinstance(tf, dict)
    frames = {t["child_frame_id"] for t in tf["transforms"]}
    assert frames == {"uav1", "uav2", "uav3"}
    assert channels["/foxglove/tf"]["schemaName"] == "foxglove.FrameTransforms"
    scene = first["/foxglove/scene"][1]
    assert isinstance(scene, dict)
    entities = {e["id"] for e in scene["entities"]}
    assert {"uav1", "uav2", "uav3"} <= entities
    assert channels["/foxglove/scene"]["schemaName"] == "foxglove.SceneUpdate"
    if "/foxglove/log" in first:  # the Log panel's lines (docs/foxglove.md)
        line = first["/foxglove/log"][1]
        assert channels["/foxglove/log"]["schemaName"] == "foxglove.Log"
        assert isinstance(line, dict) and set(line) == {
            "timestamp",
            "level",
            "message",
            "name",
            "file",
            "line",
        }
        # whichever line the subscription met first: the station's, an agent's or a vehicle's
        assert re.fullmatch(r"ground|agent\d+|uav\d+", line["name"]), line
        assert line["level"] in (1, 2, 3, 4, 5) and line["message"], line
