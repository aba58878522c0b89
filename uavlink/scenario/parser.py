"""Scenario files (TOML) → a validated :class:`~uavlink.scenario.model.Scenario`.

Loads a bundled scenario by name or a TOML file by path and checks every key against
docs/scenarios.md. Every problem is reported as one :class:`ScenarioError` line naming the
file, the key and the problem (``FILE: KEY: problem``).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import re
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uavlink.core.airframe import Airframe, airframe_presets
from uavlink.core.delay import BEFORE_START, DELAY_PROFILES, DelayProfile
from uavlink.core.law import DELAY_COMPENSATIONS, Gains
from uavlink.core.laws import LAWS
from uavlink.core.topology import GRAPH_NAMES, TopologyError, named_graph, validate_adjacency
from uavlink.scenario.model import (
    MAX_VEHICLE_ID,
    Formation,
    Obstacle,
    Reconfiguration,
    Scenario,
    VehicleSpec,
)
from uavlink.scenario.reader import ScenarioError, TableReader, type_name
from uavlink.scenario.shapes import FORMATION_SHAPES, shape_offsets

__all__ = [
    "DEFAULT_SCENARIO",
    "ScenarioError",
    "bundled_scenarios",
    "load_scenario",
    "parse_scenario",
    "with_law",
]

DEFAULT_SCENARIO = "paper-fig3"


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


_TOP_KEYS = {
    "name", "description", "seed", "duration_s", "control_period_s", "physics_substeps", "airframe",
    "topology", "gains", "delay", "reference", "vehicles", "formations", "schedule", "obstacles",
}  # fmt: skip


def parse_scenario(text: str, source: str = "<scenario>") -> Scenario:
    """Parse and validate scenario TOML ``text``; ``source`` names it in error messages."""
    r = TableReader(source)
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
        delay=_parse_delay(r, r.table(data, "delay")),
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


def _parse_airframe(r: TableReader, table: dict[str, Any]) -> Airframe:
    presets = airframe_presets()
    fields = set(Airframe.field_names())
    r.known(table, "airframe", fields | {"preset"})
    preset = r.string(table, "airframe.preset", "default", choices=tuple(sorted(presets)))
    overrides = {k: r.number(table, f"airframe.{k}", positive=True) for k in table if k != "preset"}
    try:
        return presets[preset].replace(**overrides)
    except ValueError as exc:
        raise r.fail("airframe", str(exc)) from None


def _parse_vehicles(r: TableReader, value: object) -> tuple[VehicleSpec, ...]:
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
    r: TableReader, table: dict[str, Any], vehicles: tuple[VehicleSpec, ...]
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


def _parse_gains(r: TableReader, table: dict[str, Any]) -> Gains:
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
                raise r.fail(key, f"expected true or false, got {type_name(value)}")
            values[name] = value
        elif name == "collision_scope":
            values[name] = r.string(table, key, default, choices=("neighbours", "all"))
        elif name == "delay_compensation":
            values[name] = r.string(table, key, default, choices=DELAY_COMPENSATIONS)
        elif name == "law":
            values[name] = r.string(table, key, default, choices=tuple(LAWS))
        elif name in {
            "k_goal",
            "n",
            "goal_lookahead_s",
            "prediction_horizon_s",
            "collision_lookahead_s",
        }:
            values[name] = r.number(table, key, default, non_negative=True)
        else:
            values[name] = r.number(table, key, default, positive=True)
    return Gains(**values)


def _parse_delay(r: TableReader, table: dict[str, Any]) -> DelayProfile:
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
        before_start=r.string(table, "delay.before_start", d.before_start, choices=BEFORE_START),
    )
    if profile.min_s > profile.max_s:
        raise r.fail("delay.min_s", "must not exceed delay.max_s")
    if profile.max_delay_s() > 60.0:
        raise r.fail(
            "delay", f"delays above 60 s are not supported (got up to {profile.max_delay_s():g} s)"
        )
    return profile


def _parse_formations(
    r: TableReader, table: dict[str, Any], ids: list[int]
) -> dict[str, Formation]:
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
            offsets = shape_offsets(shape, r.number(body, f"{key}.spacing_m", positive=True), ids)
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
    r: TableReader, value: object, formations: dict[str, Formation], duration: float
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


def _parse_obstacles(r: TableReader, value: object) -> tuple[Obstacle, ...]:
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


def with_law(scenario: Scenario, law: str) -> Scenario:
    """``scenario`` flying ``law`` (``[gains] law``, docs/scenarios.md), its text rewritten
    to say so, so that a log's recorded scenario and every process that loads the text fly
    the same law. A :class:`ScenarioError` if ``law`` is unknown or the text cannot be
    rewritten (then the file itself must set it)."""
    if law not in LAWS:
        raise ScenarioError(f"law must be one of {', '.join(LAWS)}, got {law!r}")
    if scenario.gains.law == law:
        return scenario
    text = scenario.text
    line = f'law = "{law}"  # set by --law'
    existing = re.compile(r"^[ \t]*law[ \t]*=.*$", re.MULTILINE)
    header = re.compile(r"^[ \t]*\[gains\][ \t]*(#.*)?$", re.MULTILINE)
    if "law" in (tomllib.loads(text).get("gains") or {}):
        text = existing.sub(line, text, count=1)
    elif header.search(text):
        text = header.sub(lambda m: f"{m.group(0)}\n{line}", text, count=1)
    else:
        text = f"{text.rstrip()}\n\n[gains]\n{line}\n"
    try:
        changed = parse_scenario(text, scenario.source)
    except ScenarioError:
        changed = None
    if changed is None or changed.gains.law != law:
        raise ScenarioError(f"{scenario.source}: cannot set the law in this file: set [gains] law")
    return scenario.replace(text=text, gains=dataclasses.replace(scenario.gains, law=law))
