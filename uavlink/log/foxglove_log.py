"""The log's ``foxglove/log`` channel: what a person reads in Foxglove's Log panel
(docs/foxglove.md, "The Log panel").

:class:`LogLines` is fed what a log records and writes one ``foxglove.Log`` message
(timestamp, level, message, name, file, line) per line worth reading, at the log time of
what it reports:

- a vehicle's STATUSTEXT (``vehicle/<id>/mavlink/down``), at its MAV_SEVERITY's level,
  named ``uav<id>``;
- the ground station's events (``ground/event``: joined, a command taken, ack, lost,
  conflict, bad input) and its obstacles (``obstacles``), named ``ground``; the batch
  engine, which has no station, writes a line per formation command (``ground/formation``)
  and the obstacles instead;
- an agent's new errors and deadline misses (``vehicle/<id>/status``) as warnings, its
  mode changes as info, named ``agent<id>``;
- the launcher's warnings (``run/log``: a participant lost, a tick unanswered), at their
  own level, with the logger's name, file and line.

The recorder feeds it from the samples it records, the batch engine from the commands and
obstacles it logs; both through :class:`~uavlink.log.writer.LogWriter`, so the live
Foxglove server serves the channel as it is written.
"""

from __future__ import annotations

from typing import Any

import msgspec

from uavlink.bus.keys import log_topic
from uavlink.bus.messages import GroundEvent, Obstacles, RunLog, Status
from uavlink.log.foxglove import LOG, schema_data, timestamp
from uavlink.log.writer import LogWriter

__all__ = [
    "DEBUG",
    "ERROR",
    "FATAL",
    "INFO",
    "LOG_TOPIC",
    "UNKNOWN",
    "WARNING",
    "LogLines",
    "log_line",
    "python_level",
    "severity_level",
]

LOG_TOPIC = log_topic("foxglove/log")
# foxglove.LogLevel
UNKNOWN, DEBUG, INFO, WARNING, ERROR, FATAL = range(6)
_PYTHON_LEVELS = {"DEBUG": DEBUG, "INFO": INFO, "WARNING": WARNING, "ERROR": ERROR}
_PYTHON_LEVELS["CRITICAL"] = FATAL
# ground/event kinds that say something went wrong (the rest: info)
_GROUND_WARNINGS = frozenset(("lost", "conflict", "bad_input"))
_json = msgspec.json.Encoder()


def severity_level(severity: int) -> int:
    """The foxglove.LogLevel of a MAVLink MAV_SEVERITY: EMERGENCY and ALERT (0, 1) fatal,
    CRITICAL and ERROR (2, 3) error, WARNING (4) warning, NOTICE and INFO (5, 6) info,
    DEBUG (7) debug; anything else unknown."""
    if 0 <= severity <= 1:
        return FATAL
    return {2: ERROR, 3: ERROR, 4: WARNING, 5: INFO, 6: INFO, 7: DEBUG}.get(severity, UNKNOWN)


def python_level(name: str) -> int:
    """The foxglove.LogLevel of a Python logging level name (unknown for another name)."""
    return _PYTHON_LEVELS.get(name.upper(), UNKNOWN)


def log_line(
    log_time_ns: int, level: int, message: str, name: str, file: str = "", line: int = 0
) -> dict[str, Any]:
    """One ``foxglove.Log`` message."""
    return {
        "timestamp": timestamp(log_time_ns),
        "level": level,
        "message": message,
        "name": name,
        "file": file,
        "line": line,
    }


class LogLines:
    """The ``foxglove/log`` channel of one log (see the module's docstring)."""

    def __init__(self, log: LogWriter) -> None:
        self.log = log
        self.lines = 0
        self._channel: int | None = None
        self._errors: dict[int, set[str]] = {}  # sysid → the errors its last status listed
        self._misses: dict[int, int] = {}
        self._modes: dict[int, str] = {}

    def write(
        self, log_time_ns: int, level: int, message: str, name: str, file: str = "", line: int = 0
    ) -> None:
        if self._channel is None:
            schema = self.log.schema(LOG, "jsonschema", schema_data(LOG))
            self._channel = self.log.register_channel(LOG_TOPIC, "json", schema)
        data = _json.encode(log_line(log_time_ns, level, message, name, file, line))
        self.log.write_message(self._channel, log_time_ns, log_time_ns, data)
        self.lines += 1

    def statustext(self, log_time_ns: int, sysid: int, severity: int, text: str) -> None:
        self.write(log_time_ns, severity_level(severity), text, f"uav{sysid}")

    def ground_event(self, log_time_ns: int, event: GroundEvent) -> None:
        who = "" if event.sysid is None else f" UAV {event.sysid}"
        level = WARNING if event.kind in _GROUND_WARNINGS else INFO
        self.write(log_time_ns, level, f"{event.kind}{who}: {event.detail}", "ground")

    def obstacles(self, log_time_ns: int, obstacles: Obstacles) -> None:
        """The obstacles the ground station set (none: no line)."""
        if not obstacles.spheres:
            return
        spheres = ", ".join(
            f"r {o.r:g} m at ({', '.join(f'{c:.0f}' for c in o.c)})" for o in obstacles.spheres
        )
        self.write(
            log_time_ns,
            INFO,
            f"obstacles: {len(obstacles.spheres)} ({spheres or 'none'})",
            "ground",
        )

    def status(self, log_time_ns: int, status: Status) -> None:
        """An agent's status: its new errors and deadline misses (warnings) and a change of
        mode (info); a status that repeats the last one writes nothing."""
        sysid, name = status.sysid, f"agent{status.sysid}"
        if status.mode and self._modes.get(sysid) != status.mode:
            self._modes[sysid] = status.mode
            self.write(log_time_ns, INFO, f"mode {status.mode}", name)
        known = self._errors.setdefault(sysid, set())
        for error in status.errors:
            if error not in known:
                self.write(log_time_ns, WARNING, error, name)
        self._errors[sysid] = set(status.errors)
        before = self._misses.get(sysid, 0)
        if status.deadline_misses > before:
            self.write(
                log_time_ns, WARNING,
                f"{status.deadline_misses - before} deadline misses ({status.deadline_misses} in all)",
                name,
            )  # fmt: skip
        self._misses[sysid] = max(before, status.deadline_misses)

    def run_log(self, log_time_ns: int, line: RunLog) -> None:
        self.write(
            log_time_ns, python_level(line.level), line.message, line.name, line.file, line.line
        )
