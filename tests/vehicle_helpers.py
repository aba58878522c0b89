"""Helpers for the vehicle tests: an in-memory client/vehicle pair, free ports, and a
subprocess vehicle with a pymavlink ``mavutil`` client (stopped and its stderr printed on
the way out)."""

from __future__ import annotations

import contextlib
import math
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
from oracles.dynamics import G, drag
from oracles.inversion import attitude_setpoint
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from uavlink import testing
from uavlink.core.airframe import load_airframe
from uavlink.mavlink.endpoint import EndpointConfig, VehicleEndpoint
from uavlink.mavlink.params import VehicleSettings
from uavlink.mavlink.states import Mode
from uavlink.mavlink.wire import MAX_DATAGRAM_BYTES, new_codec, pack_next
from uavlink.process.ports import free_udp_base
from vehicles.sim import VehicleSim

REPO = Path(__file__).resolve().parents[1]
DEFAULT_STATE = (0.0, 0.0, 3000.0, 120.0, 0.0, 0.0)


# --- in memory ----------------------------------------------------------------------------


class Client:
    """A MAVLink peer made of pymavlink's codec only (no I/O)."""

    def __init__(self, sysid: int = 255, compid: int = 190, key: bytes | None = None) -> None:
        self.codec = new_codec(sysid, compid, signing_key=key, signing_unix_s=time.time())

    def pack(self, msg: mavlink.MAVLink_message) -> bytes:
        return pack_next(self.codec, msg)

    def decode(self, frames: Sequence[bytes]) -> list[mavlink.MAVLink_message]:
        out = []
        for frame in frames:
            out.extend(
                m for m in (self.codec.parse_buffer(frame) or []) if m.get_type() != "BAD_DATA"
            )
        return out


class Pair:
    """Endpoint + simulation driven tick by tick, and a :class:`Client` talking to it."""

    def __init__(
        self,
        *,
        key: bytes | None = None,
        client_key: bytes | None = None,
        armed: bool = True,
        mode: Mode = Mode.CRUISE,
        period_s: float = 0.02,
        settings: VehicleSettings | None = None,
    ) -> None:
        self.settings = settings or VehicleSettings(airframe=load_airframe())
        self.endpoint = VehicleEndpoint(
            EndpointConfig(sysid=1, signing_key=key, unix_epoch_s=time.time()),
            self.settings,
            mode=mode,
            armed=armed,
        )
        self.sim = VehicleSim(DEFAULT_STATE, self.settings)
        self.client = Client(key=client_key)
        self.period_s = period_s
        self.t = 0.0
        self.inbox: list[mavlink.MAVLink_message] = []
        self.sim.update_control(self.endpoint.mode, self.endpoint.armed)
        self._take(self.endpoint.tick(0.0, self.sim.telemetry(0.0)))

    def _take(self, frames: Sequence[bytes]) -> list[mavlink.MAVLink_message]:
        msgs = self.client.decode(frames)
        self.inbox.extend(msgs)
        return msgs

    def send(self, msg: mavlink.MAVLink_message | bytes) -> list[mavlink.MAVLink_message]:
        """Deliver one datagram; return (and keep) the immediate replies."""
        data = msg if isinstance(msg, bytes) else self.client.pack(msg)
        self.endpoint.receive(data, self.t)
        for event in self.endpoint.next_events():
            self.sim.handle(event)
        return self._take(self.endpoint.data_to_send())

    def step(self, n: int = 1) -> list[mavlink.MAVLink_message]:
        out: list[mavlink.MAVLink_message] = []
        for _ in range(n):
            self.sim.update_control(self.endpoint.mode, self.endpoint.armed)
            self.sim.advance(self.period_s)
            self.t = round(self.t + self.period_s, 9)
            frames = self.endpoint.tick(self.t, self.sim.telemetry(self.t))
            for event in self.endpoint.next_events():
                self.sim.handle(event)
            out.extend(self._take(frames))
        return out

    def of_type(self, name: str) -> list[mavlink.MAVLink_message]:
        return [m for m in self.inbox if m.get_type() == name]


def command(target: int, cmd: int, *params: float) -> mavlink.MAVLink_command_long_message:
    p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
    return mavlink.MAVLink_command_long_message(target, 1, cmd, 0, *p)


def attitude_target(
    q: Sequence[float], thrust: float, *, target: int = 1, mask: int = 7
) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_set_attitude_target_message(
        0, target, 1, mask, list(q), 0.0, 0.0, 0.0, thrust
    )


def bank_setpoint(
    state: Sequence[float], bank_rad: float, thrust_n: float | None = None
) -> tuple[list[float], float]:
    """Quaternion and thrust fraction for a coordinated level turn at ``bank_rad``
    (L = m g / cos φ),
    built with the core's own mapping as an agent would."""
    airframe = load_airframe()
    s = np.asarray(state, dtype=np.float64).reshape(1, 6)
    lift = airframe.mass_kg * G / math.cos(bank_rad)
    thrust = float(drag(s[:, 2], s[:, 3], lift, airframe)[0]) if thrust_n is None else thrust_n
    q, frac = attitude_setpoint(s, np.array([[bank_rad, lift, thrust]]), airframe)
    return [float(c) for c in q[0]], float(frac[0])


# --- ports and processes --------------------------------------------------------------------


def free_port_base(count: int) -> int:
    """A base such that base+1 .. base+count are free UDP ports on loopback right now."""
    return free_udp_base(range(1, count + 1))


class VehicleProcess:
    """``python -m uavlink vehicle ARGS`` in its own process group; stderr kept in a file."""

    def __init__(self, args: Sequence[str]) -> None:
        self.args = [sys.executable, "-m", "uavlink", "vehicle", *args]
        self._stderr = tempfile.TemporaryFile(mode="w+b")  # noqa: SIM115 (closed in stop())
        self.final_stderr = ""  # its stderr once stopped (running_vehicle)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            self.args,
            cwd=REPO,
            stdout=subprocess.DEVNULL,
            stderr=self._stderr,
            start_new_session=True,
            env=env,
        )

    def stderr(self) -> str:
        self._stderr.seek(0)
        return self._stderr.read().decode("utf-8", "replace")

    def stop(self, timeout_s: float = 5.0) -> int:
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout_s)
        return int(self.proc.returncode)


@contextlib.contextmanager
def running_vehicle(*args: str) -> Iterator[VehicleProcess]:
    """A vehicle subprocess for the duration of a ``with``; its stderr is printed afterwards
    (pytest shows it when the test fails)."""
    vehicle = VehicleProcess(args)
    try:
        yield vehicle
    finally:
        status = vehicle.stop()
        vehicle.final_stderr = vehicle.stderr()  # for checks after the with block
        print(f"--- vehicle {' '.join(args)} exited {status}; stderr:\n{vehicle.final_stderr}")
        vehicle._stderr.close()


def connect(
    port: int, *, sysid: int = 255, key: bytes | None = None, timeout_s: float = 10.0
) -> mavutil.mavfile:
    """A mavutil client that has heard the vehicle on ``port`` (heartbeats sent until it
    answers): the plugin's :func:`uavlink.testing.connect`."""
    return testing.connect(
        f"udpout:127.0.0.1:{port}", source_system=sysid, signing_key=key, timeout_s=timeout_s
    )


def wait_for(
    conn: mavutil.mavfile, type_: str | Sequence[str], timeout_s: float = 5.0, condition=None
):  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = conn.recv_match(
            type=type_, blocking=True, timeout=max(deadline - time.monotonic(), 0.01)
        )
        if msg is not None and (condition is None or condition(msg)):
            return msg
    return None


def ack_for(conn: mavutil.mavfile, cmd: int, timeout_s: float = 5.0):  # type: ignore[no-untyped-def]
    return wait_for(conn, "COMMAND_ACK", timeout_s, lambda m: m.command == cmd)


def state_from_position(msg: mavlink.MAVLink_message) -> list[float]:
    """Model-frame state ``[x, y, z, V, χ, γ]`` from a LOCAL_POSITION_NED."""
    vx, vy, vz_up = msg.vx, msg.vy, -msg.vz
    speed = math.sqrt(vx * vx + vy * vy + vz_up * vz_up)
    return [
        msg.x,
        msg.y,
        -msg.z,
        speed,
        math.atan2(vy, vx),
        math.asin(max(min(vz_up / speed, 1.0), -1.0)),
    ]


def mangled_datagram(rng: random.Random, valid: bytes) -> bytes:
    """A broken variant of the valid MAVLink frame ``valid``: random bytes, truncated, one
    bit flipped, longer than any datagram the vehicle parses, a lone start byte with junk,
    trailing junk, or empty."""
    kind = rng.randrange(7)
    if kind == 0:
        return rng.randbytes(rng.randrange(1, 400))
    if kind == 1:
        return valid[: rng.randrange(1, len(valid))]
    if kind == 2:
        b = bytearray(valid)
        b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
        return bytes(b)
    if kind == 3:
        return rng.randbytes(MAX_DATAGRAM_BYTES + rng.randrange(1, 1000))
    if kind == 4:
        return bytes([0xFD]) + rng.randbytes(rng.randrange(0, 40))
    if kind == 5:
        return valid + rng.randbytes(rng.randrange(1, 30))
    return b""


FRAME_DAMAGES = ("none", "crc", "flags", "signature", "unknown id")


def damaged_frame(frame: bytes, damage: str) -> bytes:
    """A whole MAVLink 2 ``frame`` with one :data:`FRAME_DAMAGES`: its CRC broken, an
    incompatibility flag other than signing set, its signature broken (if it is signed),
    a message id no dialect has; ``"none"`` leaves it as it is."""
    b = bytearray(frame)
    if damage == "crc":
        b[10 + b[1]] ^= 0x5A
    elif damage == "flags":
        b[2] |= 0x04
    elif damage == "signature" and b[2] & 0x01:
        b[-2] ^= 0x01
    elif damage == "unknown id":
        b[9] = 0x7F
    return bytes(b)
