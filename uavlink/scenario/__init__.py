"""Scenario files (TOML): format, validation and the bundled scenarios.

A scenario fixes everything a run needs: vehicles and their initial states, airframe,
topology, gains, delay and loss, the reference ``p_0(t) = p0 + v0 t``, named formations,
a reconfiguration schedule, obstacles, duration, control period, physics sub-steps and
seed. The format is documented in docs/scenarios.md. Every problem is reported as one
:class:`ScenarioError` line naming the file, the key and the problem.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uavlink.core.airframe import Airframe, airframe_presets
from uavlink.core.delay import DELAY_PROFILES, DelayProfile
from uavlink.core.law import Gains, formation_frame
from uavlink.core.topology import GRAPH_NAMES, TopologyError, named_graph, validate_adjacency
from uavlink.errors import UserError

__all__ = [
    "DEFAULT_SCENARIO",
    "FORMATION_SHAPES",
    "MAX_VEHICLE_ID",
    "Formation",
    "Obstacle",
    "Reconfiguration",
    "Scenario",
    "ScenarioError",
    "VehicleSpec",
    "bundled_scenarios",
    "load_scenario",
    "parse_scenario",
]

FloatArray = NDArray[np.float64]
DEFAULT_SCENARIO = "paper-fig3"
# Vehicle ids are MAVLink system ids (1–255) wherever a MAVLink endpoint exists (the swarm
# engine checks that); the batch engine flies larger swarms, up to 2^20 − 1 ids.
MAX_VEHICLE_ID = (1 << 20) - 1
FORMATION_SHAPES = ("line", "column", "v", "circle", "triangle")


class ScenarioError(UserError):
    """A scenario that cannot be flown: ``FILE: KEY: problem``."""


@dataclass(frozen=True, slots=True)
class VehicleSpec:
    """One vehicle: id (the MAVLink sysid in the swarm engine) and initial state (radians)."""

    id: int
    position_m: tuple[float, float, float]
    speed_mps: float
    heading_rad: float | None  # None: drawn from the seed ("arbitrary direction")
    flight_path_rad: float = 0.0


@dataclass(frozen=True, slots=True)
class Formation:
    """Named formation: offset ``d_i`` per vehicle id in the formation frame (fwd, right, up)."""

    name: str
    offsets_m: dict[int, tuple[float, float, float]]


@dataclass(frozen=True, slots=True)
class Reconfiguration:
    t_s: float
    formation: str


@dataclass(frozen=True, slots=True)
class Obstacle:
    """Bounding sphere of an obstacle (Section 3.2)."""

    centre_m: tuple[float, float, float]
    radius_m: float


@dataclass(frozen=True)
class Scenario:
    name: str
    source: str
    text: str
    airframe: Airframe
    vehicles: tuple[VehicleSpec, ...]
    adjacency: NDArray[np.int64]
    gains: Gains
    delay: DelayProfile
    p0_m: tuple[float, float, float]
    v0_mps: tuple[float, float, float]
    formations: dict[str, Formation]
    schedule: tuple[Reconfiguration, ...]
    obstacles: tuple[Obstacle, ...]
    duration_s: float
    control_period_s: float
    physics_substeps: int
    seed: int
    description: str = ""
    warnings: tuple[str, ...] = field(default=())

    @property
    def vehicle_ids(self) -> list[int]:
        return [v.id for v in self.vehicles]

    @property
    def period_ms(self) -> int:
        return round(self.control_period_s * 1000)

    @property
    def ticks(self) -> int:
        """Number of control ticks in the run (the last state is at ``ticks · Δt``)."""
        return round(self.duration_s / self.control_period_s)

    def replace(self, **changes: Any) -> Scenario:
        return dataclasses.replace(self, **changes)

    def initial_states(self) -> FloatArray:
        """``(N, 6)`` initial ``[x, y, z, V, χ, γ]``; missing headings drawn from the seed."""
        rng = np.random.default_rng(self.seed)
        drawn = rng.uniform(-math.pi, math.pi, size=len(self.vehicles))
        rows = []
        for spec, heading in zip(self.vehicles, drawn, strict=True):
            chi = heading if spec.heading_rad is None else spec.heading_rad
            rows.append([*spec.position_m, spec.speed_mps, chi, spec.flight_path_rad])
        return np.array(rows, dtype=np.float64)

    def formation_offsets(self, name: str) -> FloatArray:
        """``(N, 3)`` offsets ``d_i`` of formation ``name`` in the model frame.

        Rotated from the formation frame as docs/paper-notes.md, "Formations", says.
        """
        rot = formation_frame(np.asarray(self.v0_mps))
        local = np.array([self.formations[name].offsets_m[i] for i in self.vehicle_ids])
        return np.asarray(local @ rot.T)

    def reference(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """``p_0(t)``, ``v_0`` of Eq. 23 (a straight, constant-speed reference)."""
        v0 = np.asarray(self.v0_mps, dtype=np.float64)
        return np.asarray(self.p0_m) + v0 * t_s, v0

    def active_formation(self, t_s: float) -> int:
        """Index into ``schedule`` of the formation commanded at ``t_s``."""
        idx = 0
        for k, item in enumerate(self.schedule):
            if item.t_s <= t_s + 1e-9:
                idx = k
        return idx


# -- loading -------------------------------------------------------------------------------


def bundled_scenarios() -> dict[str, str]:
    """Bundled scenario name → its description's first line."""
    out = {}
    folder = resources.files("uavlink.scenario").joinpath("bundled")
    for entry in sorted(folder.iterdir(), key=lambda e: e.name):
        if entry.name.endswith(".toml"):
            description = str(tomllib.loads(entry.read_text("utf-8")).get("description", ""))
            out[entry.name.removesuffix(".toml")] = description.strip().split("\n")[0]
    return out


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A bundled scenario by name, or a TOML file by path."""
    text_name = str(name_or_path)
    path = Path(text_name)
    if path.suffix == ".toml" or path.exists() or "/" in text_name:
        if not path.is_file():
            raise ScenarioError(f"{text_name}: no such scenario file")
        try:
            text = path.read_text("utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ScenarioError(f"{text_name}: cannot read: {exc}") from None
        return parse_scenario(text, source=text_name)
    resource = resources.files("uavlink.scenario").joinpath("bundled", f"{text_name}.toml")
    if not resource.is_file():
        names = ", ".join(bundled_scenarios())
        raise ScenarioError(
            f"{text_name}: no such scenario file or bundled scenario (bundled: {names})"
        )
    return parse_scenario(resource.read_text("utf-8"), source=f"{text_name} (bundled)")


class _Reader:
    """Typed access to a TOML table that reports ``source: key: problem``."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str, problem: str) -> ScenarioError:
        return ScenarioError(f"{self.source}: {key}: {problem}")

    def table(self, data: dict[str, Any], key: str, *, required: bool = False) -> dict[str, Any]:
        value = data.get(key.rsplit(".", 1)[-1])
        if value is None:
            if required:
                raise self.fail(key, "missing (a table is required)")
            return {}
        if not isinstance(value, dict):
            raise self.fail(key, f"expected a table, got {_type_name(value)}")
        return value

    def number(
        self,
        data: dict[str, Any],
        key: str,
        default: float | None = None,
        *,
        positive: bool = False,
        non_negative: bool = False,
    ) -> float:
        name = key.rsplit(".", 1)[-1]
        if name not in data:
            if default is None:
                raise self.fail(key, "missing (a number is required)")
            return default
        value = data[name]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, f"expected a number, got {_type_name(value)}")
        value = float(value)
        if not math.isfinite(value):
            raise self.fail(key, "must be finite")
        if positive and value <= 0:
            raise self.fail(key, f"must be positive, got {value:g}")
        if non_negative and value < 0:
            raise self.fail(key, f"must not be negative, got {value:g}")
        return value

    def integer(
        self,
        data: dict[str, Any],
        key: str,
        default: int | None = None,
        *,
        minimum: int | None = None,
    ) -> int:
        name = key.rsplit(".", 1)[-1]
        if name not in data:
            if default is None:
                raise self.fail(key, "missing (an integer is required)")
            return default
        value = data[name]
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"expected an integer, got {_type_name(value)}")
        if minimum is not None and value < minimum:
            raise self.fail(key, f"must be at least {minimum}, got {value}")
        return value

    def string(
        self,
        data: dict[str, Any],
        key: str,
        default: str | None = None,
        *,
        choices: tuple[str, ...] = (),
    ) -> str:
        name = key.rsplit(".", 1)[-1]
        if name not in data:
            if default is None:
                raise self.fail(key, "missing (a string is required)")
            return default
        value = data[name]
        if not isinstance(value, str):
            raise self.fail(key, f"expected a string, got {_type_name(value)}")
        if choices and value not in choices:
            raise self.fail(key, f"unknown value {value!r} (expected one of: {', '.join(choices)})")
        return value

    def vec3(
        self, data: dict[str, Any], key: str, default: tuple[float, float, float] | None = None
    ) -> tuple[float, float, float]:
        name = key.rsplit(".", 1)[-1]
        if name not in data:
            if default is None:
                raise self.fail(key, "missing (expected [x, y, z])")
            return default
        value = data[name]
        if (
            not isinstance(value, list)
            or len(value) != 3
            or any(
                isinstance(c, bool) or not isinstance(c, (int, float)) or not math.isfinite(c)
                for c in value
            )
        ):
            raise self.fail(key, f"expected [x, y, z] of three finite numbers, got {value!r}")
        return (float(value[0]), float(value[1]), float(value[2]))

    def known(
        self, data: dict[str, Any], prefix: str, allowed: set[str] | tuple[str, ...] | list[str]
    ) -> None:
        for key in data:
            if key not in allowed:
                where = f"{prefix}.{key}" if prefix else key
                raise self.fail(
                    where, f"unknown key (expected one of: {', '.join(sorted(allowed))})"
                )


def _type_name(value: object) -> str:
    return {dict: "a table", list: "an array", str: "a string", bool: "a boolean"}.get(
        type(value), type(value).__name__
    )


_TOP_KEYS = {
    "name", "description", "seed", "duration_s", "control_period_s", "physics_substeps", "airframe",
    "topology", "gains", "delay", "reference", "vehicles", "formations", "schedule", "obstacles",
}  # fmt: skip


def parse_scenario(text: str, source: str = "<scenario>") -> Scenario:
    """Parse and validate scenario TOML ``text``; ``source`` names it in error messages."""
    r = _Reader(source)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: TOML syntax error: {exc}") from None
    r.known(data, "", _TOP_KEYS)
    name = r.string(data, "name", Path(source.split(" ", maxsplit=1)[0]).stem)
    period = r.number(data, "control_period_s", 0.02, positive=True)
    if abs(period * 1000 - round(period * 1000)) > 1e-9 or round(period * 1000) < 1:
        raise r.fail(
            "control_period_s",
            f"must be a whole number of milliseconds, got {period:g}",
        )
    duration = r.number(data, "duration_s", positive=True)
    if duration < period:
        raise r.fail("duration_s", f"must be at least one control period ({period:g} s)")
    airframe = _parse_airframe(r, r.table(data, "airframe"))
    vehicles = _parse_vehicles(r, data.get("vehicles"))
    ids = [v.id for v in vehicles]
    adjacency, warnings = _parse_topology(r, r.table(data, "topology"), vehicles)
    formations = _parse_formations(r, r.table(data, "formations", required=True), ids)
    schedule = _parse_schedule(r, data.get("schedule"), formations, duration)
    ref = r.table(data, "reference", required=True)
    r.known(ref, "reference", {"p0", "v0"})
    centroid = tuple(float(c) for c in np.mean([v.position_m for v in vehicles], axis=0))
    p0 = r.vec3(ref, "reference.p0", (centroid[0], centroid[1], centroid[2]))
    v0 = r.vec3(ref, "reference.v0")
    return Scenario(
        name=name,
        source=source,
        text=text,
        description=r.string(data, "description", ""),
        airframe=airframe,
        vehicles=vehicles,
        adjacency=adjacency,
        gains=_parse_gains(r, r.table(data, "gains")),
        delay=_parse_delay(r, r.table(data, "delay"), period),
        p0_m=p0,
        v0_mps=v0,
        formations=formations,
        schedule=schedule,
        obstacles=_parse_obstacles(r, data.get("obstacles")),
        duration_s=duration,
        control_period_s=round(period * 1000) / 1000,
        physics_substeps=r.integer(data, "physics_substeps", 2, minimum=1),
        seed=r.integer(data, "seed", 0, minimum=0),
        warnings=tuple(warnings),
    )


def _parse_airframe(r: _Reader, table: dict[str, Any]) -> Airframe:
    presets = airframe_presets()
    fields = set(Airframe.field_names())
    r.known(table, "airframe", fields | {"preset"})
    preset = r.string(table, "airframe.preset", "default", choices=tuple(sorted(presets)))
    overrides = {k: r.number(table, f"airframe.{k}", positive=True) for k in table if k != "preset"}
    try:
        return presets[preset].replace(**overrides)
    except ValueError as exc:
        raise r.fail("airframe", str(exc)) from None


def _parse_vehicles(r: _Reader, value: object) -> tuple[VehicleSpec, ...]:
    if not isinstance(value, list) or not value:
        raise r.fail("vehicles", "missing or empty (expected one [[vehicles]] table per vehicle)")
    specs, seen = [], set()
    for k, item in enumerate(value):
        key = f"vehicles[{k}]"
        if not isinstance(item, dict):
            raise r.fail(key, "expected a table")
        r.known(item, key, {"id", "position", "speed_mps", "heading_deg", "flight_path_deg"})
        vid = r.integer(item, f"{key}.id", k + 1, minimum=1)
        if vid > MAX_VEHICLE_ID:
            raise r.fail(f"{key}.id", f"must be at most {MAX_VEHICLE_ID}, got {vid}")
        if vid in seen:
            raise r.fail(f"{key}.id", f"duplicate vehicle id {vid}")
        seen.add(vid)
        heading = item.get("heading_deg")
        specs.append(
            VehicleSpec(
                id=vid,
                position_m=r.vec3(item, f"{key}.position"),
                speed_mps=r.number(item, f"{key}.speed_mps", positive=True),
                heading_rad=None
                if heading is None
                else math.radians(r.number(item, f"{key}.heading_deg")),
                flight_path_rad=math.radians(r.number(item, f"{key}.flight_path_deg", 0.0)),
            )
        )
    return tuple(specs)


def _parse_topology(
    r: _Reader, table: dict[str, Any], vehicles: tuple[VehicleSpec, ...]
) -> tuple[NDArray[np.int64], list[str]]:
    r.known(table, "topology", {"graph", "adjacency", "k"})
    n = len(vehicles)
    try:
        if "adjacency" in table:
            if "graph" in table:
                raise r.fail("topology", "give either graph or adjacency, not both")
            matrix = table["adjacency"]
            if (
                not isinstance(matrix, list)
                or len(matrix) != n
                or any(not isinstance(row, list) or len(row) != n for row in matrix)
            ):
                raise r.fail(
                    "topology.adjacency", f"expected a {n}×{n} matrix (one row per vehicle)"
                )
        else:
            graph = r.string(table, "topology.graph", "complete", choices=GRAPH_NAMES)
            positions = np.array([v.position_m for v in vehicles])
            matrix = named_graph(
                graph, n, k=r.integer(table, "topology.k", 2, minimum=1), positions=positions
            )
        return validate_adjacency(matrix)
    except TopologyError as exc:
        raise r.fail("topology", str(exc)) from None


def _parse_gains(r: _Reader, table: dict[str, Any]) -> Gains:
    defaults = Gains()
    names = [f.name for f in dataclasses.fields(Gains)]
    r.known(table, "gains", names)
    values: dict[str, Any] = {}
    for name in names:
        default = getattr(defaults, name)
        key = f"gains.{name}"
        if name == "obstacles_enabled":
            value = table.get(name, default)
            if not isinstance(value, bool):
                raise r.fail(key, f"expected true or false, got {_type_name(value)}")
            values[name] = value
        elif name == "collision_scope":
            values[name] = r.string(table, key, default, choices=("neighbours", "all"))
        elif name == "delay_compensation":
            values[name] = r.string(table, key, default, choices=("reference", "none"))
        elif name in {"k_goal", "n", "goal_lookahead_s"}:
            values[name] = r.number(table, key, default, non_negative=True)
        else:
            values[name] = r.number(table, key, default, positive=True)
    return Gains(**values)


def _parse_delay(r: _Reader, table: dict[str, Any], period: float) -> DelayProfile:
    names = [f.name for f in dataclasses.fields(DelayProfile)]
    r.known(table, "delay", {*names, "profile"} - {"kind"})
    kind = r.string(table, "delay.profile", "constant", choices=DELAY_PROFILES)
    d = DelayProfile()
    trace: tuple[tuple[float, float], ...] = ()
    if kind == "trace":
        raw = table.get("trace")
        if (
            not isinstance(raw, list)
            or not raw
            or any(
                not isinstance(p, list)
                or len(p) != 2
                or not all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in p)
                for p in raw
            )
        ):
            raise r.fail("delay.trace", "expected a non-empty array of [t_s, tau_s] pairs")
        trace = tuple((float(t), float(tau)) for t, tau in raw)
        if any(b[0] <= a[0] for a, b in itertools.pairwise(trace)):
            raise r.fail("delay.trace", "times must increase")
        if any(tau < 0 for _, tau in trace):
            raise r.fail("delay.trace", "delays must not be negative")
    loss = r.number(table, "delay.loss", 0.0, non_negative=True)
    if loss >= 1.0:
        raise r.fail("delay.loss", f"must be below 1 (a probability), got {loss:g}")
    profile = DelayProfile(
        kind=kind,
        tau_s=r.number(table, "delay.tau_s", d.tau_s, non_negative=True),
        amplitude_s=r.number(table, "delay.amplitude_s", d.amplitude_s, non_negative=True),
        period_s=r.number(table, "delay.period_s", d.period_s, positive=True),
        walk_std_s=r.number(table, "delay.walk_std_s", d.walk_std_s, non_negative=True),
        min_s=r.number(table, "delay.min_s", d.min_s, non_negative=True),
        max_s=r.number(table, "delay.max_s", d.max_s, positive=True),
        trace=trace,
        loss=loss,
    )
    if profile.min_s > profile.max_s:
        raise r.fail("delay.min_s", "must not exceed delay.max_s")
    if profile.max_delay_s() > 60.0:
        raise r.fail(
            "delay", f"delays above 60 s are not supported (got up to {profile.max_delay_s():g} s)"
        )
    _ = period
    return profile


def _shape_offsets(
    shape: str, spacing: float, ids: list[int]
) -> dict[int, tuple[float, float, float]]:
    n = len(ids)
    k = np.arange(n, dtype=np.float64)
    # Slots are filled centre-out: the first vehicle at the centre (apex), then alternately
    # right and left (ahead and behind), so switching between shapes keeps the lateral order
    # and nobody crosses anybody.
    rank = np.ceil(k / 2)
    side = np.where(k % 2 == 1, 1.0, -1.0) * (k > 0)
    if n % 2 == 0:  # even count: no centre slot, shift by half a spacing
        lateral = (side * rank - 0.5) * spacing
    else:
        lateral = side * rank * spacing
    if shape == "line":  # abreast
        pts = np.stack([np.zeros(n), lateral, np.zeros(n)], axis=1)
    elif shape == "column":  # in trail, the first vehicle in front
        pts = np.stack([-k * spacing, np.zeros(n), np.zeros(n)], axis=1)
        pts[:, 0] -= pts[:, 0].mean()
    elif shape == "v":  # the first vehicle at the apex, arms swept back 45°
        arm = rank * spacing
        pts = np.stack([-arm, side * arm, np.zeros(n)], axis=1)
        pts[:, 0] -= pts[:, 0].mean()
    elif shape == "circle":
        radius = spacing / (2 * math.sin(math.pi / n)) if n > 1 else 0.0
        ang = 2 * math.pi * k / max(n, 1)
        pts = np.stack([radius * np.cos(ang), radius * np.sin(ang), np.zeros(n)], axis=1)
    else:  # triangle: equilateral rows 1, 2, 3, ... behind the leader
        rows: list[tuple[float, float]] = []
        row = 0
        while len(rows) < n:
            for c in range(row + 1):
                rows.append((-row * spacing * math.sqrt(3) / 2, (c - row / 2) * spacing))
            row += 1
        pts = np.array([[x, y, 0.0] for x, y in rows[:n]])
        pts[:, 0] -= pts[:, 0].mean()
    return {vid: (float(p[0]), float(p[1]), float(p[2])) for vid, p in zip(ids, pts, strict=True)}


def _parse_formations(r: _Reader, table: dict[str, Any], ids: list[int]) -> dict[str, Formation]:
    if not table:
        raise r.fail("formations", "at least one formation is required")
    out = {}
    for fname, body in table.items():
        key = f"formations.{fname}"
        if not isinstance(body, dict):
            raise r.fail(key, "expected a table of offsets by vehicle id, or shape + spacing_m")
        if "shape" in body:
            r.known(body, key, {"shape", "spacing_m"})
            shape = r.string(body, f"{key}.shape", choices=FORMATION_SHAPES)
            offsets = _shape_offsets(shape, r.number(body, f"{key}.spacing_m", positive=True), ids)
        else:
            offsets = {}
            for vid_text in body:
                if not vid_text.isdigit() or int(vid_text) not in ids:
                    raise r.fail(
                        f"{key}.{vid_text}",
                        f"not a vehicle id of this scenario (ids: {', '.join(map(str, ids))})",
                    )
                offsets[int(vid_text)] = r.vec3(body, f"{key}.{vid_text}")
            missing = [i for i in ids if i not in offsets]
            if missing:
                raise r.fail(key, f"no offset for vehicle(s) {', '.join(map(str, missing))}")
        out[fname] = Formation(name=fname, offsets_m=offsets)
    return out


def _parse_schedule(
    r: _Reader, value: object, formations: dict[str, Formation], duration: float
) -> tuple[Reconfiguration, ...]:
    if value is None:
        first = next(iter(formations))
        return (Reconfiguration(0.0, first),)
    if not isinstance(value, list) or not value:
        raise r.fail("schedule", "expected one or more [[schedule]] tables")
    items: list[Reconfiguration] = []
    for k, item in enumerate(value):
        key = f"schedule[{k}]"
        if not isinstance(item, dict):
            raise r.fail(key, "expected a table")
        r.known(item, key, {"t_s", "formation"})
        t = r.number(item, f"{key}.t_s", non_negative=True)
        fname = r.string(item, f"{key}.formation")
        if fname not in formations:
            raise r.fail(
                f"{key}.formation",
                f"unknown formation {fname!r} (defined: {', '.join(formations)})",
            )
        if items and t <= items[-1].t_s:
            raise r.fail(f"{key}.t_s", "schedule times must increase")
        if t > duration:
            raise r.fail(f"{key}.t_s", f"after the end of the run ({duration:g} s)")
        items.append(Reconfiguration(t, fname))
    if items[0].t_s > 0:
        raise r.fail("schedule[0].t_s", "the first formation must start at t_s = 0")
    return tuple(items)


def _parse_obstacles(r: _Reader, value: object) -> tuple[Obstacle, ...]:
    if value is None:
        return ()
    if not isinstance(value, list):
        raise r.fail("obstacles", "expected [[obstacles]] tables")
    out = []
    for k, item in enumerate(value):
        key = f"obstacles[{k}]"
        if not isinstance(item, dict):
            raise r.fail(key, "expected a table")
        r.known(item, key, {"centre", "radius_m"})
        out.append(
            Obstacle(
                r.vec3(item, f"{key}.centre"), r.number(item, f"{key}.radius_m", positive=True)
            )
        )
    return tuple(out)
