"""The MAVLink 2 signing key of a process: one syntax for every command that takes one
(docs/vehicle.md, "Signing").

``--signing-key HEX|FILE`` is 64 hex digits (a 32-byte key) or the path of a file holding
them (surrounding whitespace ignored); without the option, the environment variable
:data:`SIGNING_KEY_ENV` is read, with the same syntax (empty: no key). A launcher passes its
key to its children in that variable, never on their command line: a command line is
visible to every user of the machine (``ps``, ``/proc/<pid>/cmdline``), a process's
environment only to its owner. A bad key is one :class:`UserError` line that never repeats
what was given (it may be a mistyped key).
"""

from __future__ import annotations

import argparse
import os
import re
from collections.abc import Mapping
from pathlib import Path

from uavlink.errors import UserError

__all__ = [
    "KEY_BYTES",
    "SIGNING_KEY_ENV",
    "add_signing_key_argument",
    "child_environment",
    "parse_signing_key",
    "signing_key_from_args",
]

SIGNING_KEY_ENV = "UAVLINK_SIGNING_KEY"
KEY_BYTES = 32
_HEX_KEY = re.compile(r"[0-9a-fA-F]{64}")
_MAX_FILE_BYTES = 4096  # a key file is 64 hex digits and a newline; anything larger is not one


def add_signing_key_argument(parser: argparse._ActionsContainer, what: str) -> None:
    """``--signing-key HEX|FILE``; ``what`` says what the key signs and checks."""
    parser.add_argument(
        "--signing-key",
        metavar="HEX|FILE",
        help=f"MAVLink 2 signing key: 64 hex digits, or a file holding them ({what}); default"
        f" ${SIGNING_KEY_ENV}, same syntax. Prefer a file or the variable: a command line is"
        " visible to every user of the machine",
    )


def _from_text(text: str, source: str) -> bytes:
    text = text.strip()
    if _HEX_KEY.fullmatch(text):
        return bytes.fromhex(text)
    hexish = bool(text) and all(c in "0123456789abcdefABCDEF" for c in text)
    detail = f"{len(text)} hex digits" if hexish else "not hex digits"
    raise UserError(f"{source}: a signing key is 64 hex digits (32 bytes); got {detail}")


def parse_signing_key(value: str, source: str = "--signing-key") -> bytes:
    """The key ``value`` names: 64 hex digits, or a file holding them (UserError if neither).

    ``source`` names where the value came from in the error line (the option or the
    environment variable). The value itself is never repeated; a file's path is."""
    if _HEX_KEY.fullmatch(value.strip()):
        return bytes.fromhex(value.strip())
    path = Path(value)
    if not path.is_file():
        hexish = bool(value) and all(c in "0123456789abcdefABCDEF" for c in value.strip())
        if hexish:  # a key of the wrong length, not a path: say so without repeating it
            _from_text(value, source)
        raise UserError(f"{source}: neither 64 hex digits nor a readable key file")
    try:
        with path.open("rb") as file:
            data = file.read(_MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise UserError(f"{source} {value}: {exc.strerror or exc}") from None
    if len(data) > _MAX_FILE_BYTES:
        raise UserError(f"{source} {value}: not a key file (larger than {_MAX_FILE_BYTES} bytes)")
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError:
        raise UserError(f"{source} {value}: a key file holds 64 hex digits (ASCII)") from None
    return _from_text(text, f"{source} {value}")


def signing_key_from_args(
    value: str | None, environ: Mapping[str, str] | None = None
) -> bytes | None:
    """The key of ``--signing-key`` (``value``) or else of :data:`SIGNING_KEY_ENV` in
    ``environ`` (default ``os.environ``); None if neither gives one."""
    if value is not None:
        return parse_signing_key(value, "--signing-key")
    env = os.environ if environ is None else environ
    text = env.get(SIGNING_KEY_ENV, "")
    if not text.strip():
        return None
    return parse_signing_key(text, SIGNING_KEY_ENV)


def child_environment(key: bytes | None) -> dict[str, str]:
    """The environment entry that gives a child process ``key``; without one, the variable
    set empty, so that a child never signs with a key its launcher was not given."""
    if key is None:
        return {SIGNING_KEY_ENV: ""}
    if len(key) != KEY_BYTES:
        raise ValueError(f"a signing key is {KEY_BYTES} bytes, got {len(key)}")
    return {SIGNING_KEY_ENV: key.hex()}
