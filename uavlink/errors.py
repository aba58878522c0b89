"""The two kinds of bad input in uavlink: a user's (an error) vs. a misbehaving peer's (counted).

``UserError`` is raised for input a person gave us (a scenario file, a command-line
value); the CLI turns it into one line on stderr and exit status 2. Problems caused by a
network peer are never exceptions that escape a process: they are counted and survived
(see :mod:`uavlink.mavlink.endpoint`).
"""

from __future__ import annotations

__all__ = ["UserError"]


class UserError(Exception):
    """Bad input from a user: reported as one line, exit status 2, never a traceback."""

    exit_status = 2
