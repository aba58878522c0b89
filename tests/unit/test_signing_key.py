"""The one signing-key syntax (``--signing-key HEX|FILE``, ``$UAVLINK_SIGNING_KEY``): what is
a key, and a bad one is one line that never repeats what was given."""

from __future__ import annotations

from pathlib import Path

import pytest

from uavlink.errors import UserError
from uavlink.process.signing import (
    SIGNING_KEY_ENV,
    child_environment,
    parse_signing_key,
    signing_key_from_args,
)

KEY = bytes(range(32))


def test_hex_file_and_environment_give_the_same_key(tmp_path: Path) -> None:
    file = tmp_path / "key"
    file.write_text(KEY.hex().upper() + "\n")
    assert parse_signing_key(KEY.hex()) == KEY
    assert parse_signing_key(f"  {KEY.hex()}\n") == KEY
    assert parse_signing_key(str(file)) == KEY
    assert signing_key_from_args(None, {SIGNING_KEY_ENV: KEY.hex()}) == KEY
    assert signing_key_from_args(None, {SIGNING_KEY_ENV: str(file)}) == KEY
    # the option wins over the variable; an empty variable is no key
    assert signing_key_from_args(str(file), {SIGNING_KEY_ENV: bytes(32).hex()}) == KEY
    assert signing_key_from_args(None, {SIGNING_KEY_ENV: ""}) is None
    assert signing_key_from_args(None, {}) is None


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("abcd", "got 4 hex digits"),
        (KEY.hex() + "00", "got 66 hex digits"),
        ("correct horse battery staple", "neither 64 hex digits nor a readable key file"),
        ("", "neither 64 hex digits"),
    ],
)
def test_a_bad_key_is_one_line_without_the_key(text: str, says: str) -> None:
    with pytest.raises(UserError) as err:
        parse_signing_key(text)
    line = str(err.value)
    assert says in line and "\n" not in line
    assert not text or text not in line


def test_a_bad_key_file_names_the_file_not_its_content(tmp_path: Path) -> None:
    file = tmp_path / "key"
    file.write_text(KEY.hex()[:-2] + "zz")  # a typo in the last two digits
    with pytest.raises(UserError) as err:
        parse_signing_key(str(file))
    assert str(file) in str(err.value) and "not hex digits" in str(err.value)
    assert KEY.hex()[:-2] not in str(err.value)
    big = tmp_path / "big"
    big.write_bytes(b"0" * 5000)
    with pytest.raises(UserError, match="not a key file"):
        parse_signing_key(str(big))
    with pytest.raises(UserError, match=SIGNING_KEY_ENV):
        signing_key_from_args(None, {SIGNING_KEY_ENV: "12"})


def test_children_get_the_key_or_an_empty_variable() -> None:
    assert child_environment(KEY) == {SIGNING_KEY_ENV: KEY.hex()}
    assert child_environment(None) == {SIGNING_KEY_ENV: ""}  # never the launcher's own
    with pytest.raises(ValueError, match="32 bytes"):
        child_environment(b"short")
