"""SecOC-style authentication of commands: a truncated MAC over data ID, freshness and payload.

The MAC is HMAC-SHA256 (RFC 2104, FIPS 198-1) truncated to its first 16 bits, over the
command's 16-bit data ID, the 32-bit freshness value (the tick the command is for, which
the receiver knows and which is never sent in full) and the payload bytes 1..5 (counter,
sequence number, input). A classic CAN frame of 8 bytes leaves 16 bits for it: a forger
without the key is accepted with probability 2^-16 per frame, and every failure counts as
an E2E error, so the receiver's state machine goes INVALID long before a forgery can
succeed by chance. SecOC usually takes AES-128-CMAC; HMAC-SHA256 comes with Python's
standard library and the truncation and freshness handling are the same.
"""

from __future__ import annotations

import hashlib
import hmac
from dataclasses import replace
from pathlib import Path

from nvsc.errors import ConfigError
from transport.frames import Command, encode
from transport.ids import e2e_data_id

MAC_BYTES = 2


def load_key(path: str | Path) -> bytes:
    """The key in ``path`` (its raw bytes; at least 16)."""
    try:
        key = Path(path).read_bytes()
    except OSError as exc:
        raise ConfigError(str(path), "e2e.mac_key_file", f"cannot read: {exc.strerror}") from exc
    if len(key) < 16:
        raise ConfigError(str(path), "e2e.mac_key_file", f"{len(key)} bytes; needs >= 16")
    return key


def mac16(key: bytes, data_id: int, freshness: int, payload: bytes) -> int:
    """The truncated MAC of ``payload`` (command bytes 1..5) for ``data_id`` and ``freshness``."""
    msg = data_id.to_bytes(2, "little") + (freshness % 2**32).to_bytes(4, "little") + payload
    return int.from_bytes(hmac.digest(key, msg, hashlib.sha256)[:MAC_BYTES], "little")


def authenticate(cmd: Command, key: bytes, freshness: int) -> Command:
    """``cmd`` with its MAC for ``freshness`` (the full tick it is for)."""
    _, data = encode(replace(cmd, mac=0))
    return replace(cmd, mac=mac16(key, e2e_data_id(cmd.vehicle), freshness, data[1:6]))


def verify(cmd: Command, data: bytes, key: bytes, freshness: int) -> bool:
    """Whether the received command ``cmd`` (payload ``data``) carries the MAC for ``freshness``."""
    return hmac.compare_digest(
        mac16(key, e2e_data_id(cmd.vehicle), freshness, data[1:6]).to_bytes(2, "little"),
        cmd.mac.to_bytes(2, "little"),
    )
