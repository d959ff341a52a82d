"""MAVLink 2 signing keys: 32 bytes, written as 64 hexadecimal digits.

The one place keys are parsed, shared by the simulated vehicles (``tcpf-sim-vehicle
--signing-key-file``), the agents' MAVLink link and the launcher, so that all of them accept and
reject the same files with the same messages.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["load_signing_key", "parse_signing_key"]


def parse_signing_key(text: str) -> bytes:
    """A 32-byte MAVLink signing key from 64 hexadecimal digits (whitespace ignored)."""
    digits = "".join(text.split())
    try:
        key = bytes.fromhex(digits)
    except ValueError:
        raise ValueError(
            "a MAVLink signing key is 64 hexadecimal digits (32 bytes); "
            f"got {len(digits)} characters that are not all hex"
        ) from None
    if len(key) != 32:
        raise ValueError(f"a MAVLink signing key is 32 bytes (64 hex digits), got {len(key)} bytes")
    return key


def load_signing_key(path: str | Path) -> bytes:
    """Read a key file holding 64 hexadecimal digits (see :func:`parse_signing_key`)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="ascii")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"cannot read signing key file {p}: {exc}") from exc
    try:
        return parse_signing_key(text)
    except ValueError as exc:
        raise ValueError(f"{p}: {exc}") from None
