"""The payloads of a formation agent's tick: the setpoint and the ``control`` and ``link``
payloads of docs/logs.md, built the same way by both engines (the swarm's agents,
:mod:`uavlink.control.agent_batch`, and the batch engine's log)."""

from __future__ import annotations

from dataclasses import dataclass

from uavlink.bus.messages import Control, Link, LinkSample
from uavlink.core.inversion import Saturation

__all__ = ["AgentStep", "control_payload", "link_payload"]


def control_payload(
    sysid: int,
    tick: int,
    t: float,
    formation_id: int,
    law: tuple[list[float], list[float], list[float], list[float]],
    inputs: list[float],
    achieved: list[float],
    saturation: int,
) -> Control:
    """A ``control`` payload: the law's ``u, u_G, u_O, u_R``, the inputs ``(φ, L, T)``, the
    achieved acceleration and the :class:`Saturation` mask (with its flag names)."""
    u, u_g, u_o, u_r = law
    return Control(
        sysid=sysid, seq=tick, t=t, formation_id=formation_id, u=u, u_G=u_g, u_O=u_o, u_R=u_r,
        u_achieved=achieved, phi=inputs[0], L=inputs[1], T=inputs[2], saturation=saturation,
        saturated=Saturation.names(saturation),
    )  # fmt: skip


def link_payload(
    sysid: int,
    tick: int,
    t: float,
    period_ms: int,
    senders: list[int],
    sample_ticks: list[int],
    taus: list[float],
    losts: list[int],
) -> Link:
    """A ``link`` payload: per logged link the sender's id, the tick of the sample used
    (−1: none), τ and how many newer samples were lost (docs/logs.md)."""
    entries = []
    for sender, s, tau, lost in zip(senders, sample_ticks, taus, losts, strict=True):
        sample_t = s * period_ms / 1000.0 if s >= 0 else None
        entries.append(
            LinkSample(
                id=sender,
                sample_t=sample_t,
                delay_s=None if sample_t is None else (tick - s) * period_ms / 1000.0,
                tau_s=float(tau),
                lost=int(lost),
                dropped=lost > 0,
            )
        )
    return Link(sysid=sysid, seq=tick, t=t, neighbours=entries)


@dataclass(frozen=True, slots=True)
class AgentStep:
    """One tick's result: the setpoint (``q``, thrust fraction) and the payloads to publish."""

    q: tuple[float, float, float, float]
    thrust: float
    control: Control
    link: Link
    formation_id: int
