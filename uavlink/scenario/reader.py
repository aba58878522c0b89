"""Typed reading of a scenario's TOML tables: every problem one ``FILE: KEY: problem`` line.

:class:`TableReader` is what :mod:`uavlink.scenario.parser` reads every key with: a missing
required key, a value of the wrong type or out of range, an unknown key raise
:class:`ScenarioError` naming the file and the dotted key.
"""

from __future__ import annotations

import math
from typing import Any

from uavlink.errors import UserError

__all__ = ["ScenarioError", "TableReader", "type_name"]


class ScenarioError(UserError):
    """A scenario that cannot be flown: ``FILE: KEY: problem``."""


class TableReader:
    """Typed access to a TOML table that reports ``source: key: problem``."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str, problem: str) -> ScenarioError:
        return ScenarioError(f"{self.source}: {key}: {problem}")

    def _lookup(self, data: dict[str, Any], key: str, default: Any, what: str) -> tuple[bool, Any]:
        """``(True, value)`` of the last part of ``key`` in ``data``; ``(False, default)``
        when it is absent, and ``missing (what)`` if there is no default (required)."""
        name = key.rsplit(".", 1)[-1]
        if name in data:
            return True, data[name]
        if default is None:
            raise self.fail(key, f"missing ({what})")
        return False, default

    def table(self, data: dict[str, Any], key: str, *, required: bool = False) -> dict[str, Any]:
        value = data.get(key.rsplit(".", 1)[-1])
        if value is None:
            if required:
                raise self.fail(key, "missing (a table is required)")
            return {}
        if not isinstance(value, dict):
            raise self.fail(key, f"expected a table, got {type_name(value)}")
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
        given, value = self._lookup(data, key, default, "a number is required")
        if not given:
            return value  # the caller's default
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, f"expected a number, got {type_name(value)}")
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
        given, value = self._lookup(data, key, default, "an integer is required")
        if not given:
            return value  # the caller's default
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"expected an integer, got {type_name(value)}")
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
        given, value = self._lookup(data, key, default, "a string is required")
        if not given:
            return value  # the caller's default
        if not isinstance(value, str):
            raise self.fail(key, f"expected a string, got {type_name(value)}")
        if choices and value not in choices:
            raise self.fail(key, f"unknown value {value!r} (expected one of: {', '.join(choices)})")
        return value

    def vec3(
        self, data: dict[str, Any], key: str, default: tuple[float, float, float] | None = None
    ) -> tuple[float, float, float]:
        given, value = self._lookup(data, key, default, "expected [x, y, z]")
        if not given:
            return value  # the caller's default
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


def type_name(value: object) -> str:
    return {dict: "a table", list: "an array", str: "a string", bool: "a boolean"}.get(
        type(value), type(value).__name__
    )
