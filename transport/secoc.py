"""SecOC-style authentication of every frame that steers the loop, with a key per link.

MACs are HMAC-SHA256 (RFC 2104, FIPS 198-1) truncated, over the frame's 16-bit data ID, a
32-bit freshness value where the frame has one (the tick it is for: the receiver knows it,
so it is never sent in full) and the authenticated bytes:

========================  ==============================================  =========  =====
frame                     authenticated bytes                             freshness  bits
========================  ==============================================  =========  =====
``Command_i``             its bytes 1..5 (counter, sequence, input)       tick       16
state pair of source j    ``LeaderState``/``VehicleState_j`` and          tick       48
                          ``LeaderRef``/``PlantStatus_j`` (16 bytes), in
                          a third frame ``LeaderAuth``/``VehicleAuth_j``
``NodeHello``             its bytes 0..3 (role, index, state, pid)        none       32
``RunStart``              its 8 bytes, in ``RunStartAuth``                (t0 in     64
                                                                          the data)
========================  ==============================================  =========  =====

A classic CAN frame of 8 bytes leaves 16 bits in a command: a forger without the key is
accepted with probability 2^-16 per frame, and every failure counts as an E2E error and a
security alert. SecOC usually takes AES-128-CMAC; HMAC-SHA256 comes with Python's standard
library (``hmac.digest`` is one C call) and the truncation and freshness are the same.

**Keys.** One run key (``e2e.mac_key_file``, at least 16 bytes, readable by its owner only)
and, per link, a key derived from it with HKDF-SHA256 (RFC 5869; ``cryptography``'s) and the
link's name as ``info`` (:func:`link_names`): ``command/3``, ``state/0`` (the leader),
``hello/plant/2``, ``start``. The supervisor holds the run key and gives every node process
a key file (:class:`KeyRing`, mode 0600, removed after the run) with only the keys of the
links it sends or receives, so a node's keys cannot forge another node's commands. A
receiver shares a link's key with its sender (symmetric MACs, as in SecOC): a controller
that listens to vehicle 2's states could forge them to the other controllers that do.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import stat
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

from cryptography.hazmat.primitives import hashes
from cryptography.hazmat.primitives.kdf.hkdf import HKDF

from nvsc.errors import ConfigError
from nvsc.files import SMALL_LIMIT, read_input
from transport import ids
from transport.frames import (
    Command,
    LeaderAuth,
    NodeHello,
    RunStartAuth,
    VehicleAuth,
    encode,
)
from transport.ids import e2e_data_id

PAIR_MAC_BITS = 48
HELLO_MAC_BITS = 32
START_MAC_BITS = 64
#: Bytes of a derived link key.
LINK_KEY_BYTES = 16
#: The key file format's tag.
KEYRING_FORMAT = "nvsc-keyring-1"


def check_private(path: Path, what: str) -> None:
    """Refuse a key file that other users can read or write (``chmod 600`` fixes it)."""
    try:
        st = path.stat()
    except OSError as exc:
        raise ConfigError(str(path), what, f"cannot read: {exc.strerror}") from exc
    if not stat.S_ISREG(st.st_mode):
        raise ConfigError(str(path), what, "not a regular file")
    if st.st_mode & 0o077:
        raise ConfigError(
            str(path), what,
            f"mode {stat.S_IMODE(st.st_mode):04o}: other users can read it (chmod 600 it)",
        )  # fmt: skip


def load_key(path: str | Path) -> bytes:
    """The run key in ``path`` (its raw bytes; at least 16; the file private to its owner)."""
    path = Path(path)
    check_private(path, "e2e.mac_key_file")
    try:
        key = read_input(path, SMALL_LIMIT)
    except ValueError as exc:
        raise ConfigError(str(path), "e2e.mac_key_file", str(exc)) from exc
    if len(key) < 16:
        raise ConfigError(str(path), "e2e.mac_key_file", f"{len(key)} bytes; needs >= 16")
    return key


def derive(run_key: bytes, link: str) -> bytes:
    """The key of ``link`` (a name of :func:`link_names`): HKDF-SHA256 of the run key."""
    return HKDF(
        algorithm=hashes.SHA256(), length=LINK_KEY_BYTES, salt=b"nvsc secoc",
        info=link.encode(),
    ).derive(run_key)  # fmt: skip


def command_link(vehicle: int) -> str:
    """Link name of ``vehicle``'s commands."""
    return f"command/{vehicle}"


def state_link(source: int) -> str:
    """Link name of a source's state pairs (0: the leader)."""
    return f"state/{source}"


def hello_link(role: str, index: int) -> str:
    """Link name of a node's hellos."""
    return f"hello/{role}/{index}"


START_LINK = "start"


@dataclass(frozen=True)
class KeyRing:
    """The link keys a node may use: every one (derived from the run key) or a given set.

    Raises :class:`ConfigError` for a link it has no key of, so that a node asking for
    another node's key fails at its start, not with a silently wrong MAC.
    """

    keys: Mapping[str, bytes] = field(default_factory=dict)
    run_key: bytes | None = field(default=None, repr=False)

    def __repr__(self) -> str:  # never the keys
        return f"KeyRing(links={sorted(self.keys)}, run_key={self.run_key is not None})"

    def key(self, link: str) -> bytes:
        """The key of ``link``."""
        k = self.keys.get(link)
        if k is not None:
            return k
        if self.run_key is None:
            raise ConfigError("key file", link, "this node was given no key of that link")
        return derive(self.run_key, link)

    def restrict(self, links: Iterable[str]) -> KeyRing:
        """A ring with only ``links``' keys (what the supervisor gives a node)."""
        return KeyRing({name: self.key(name) for name in sorted(set(links))})

    def write(self, path: str | Path) -> None:
        """Write the ring's link keys to ``path``, readable by this user only (never the
        run key)."""
        body = {"format": KEYRING_FORMAT, "links": {k: v.hex() for k, v in self.keys.items()}}
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, 0o600)
        with os.fdopen(fd, "w") as fh:
            json.dump(body, fh)

    @classmethod
    def read(cls, path: str | Path) -> KeyRing:
        """The ring written by :meth:`write` (refused if other users can read it)."""
        path = Path(path)
        check_private(path, "--keys")
        try:
            body = json.loads(read_input(path, SMALL_LIMIT))
            if body.get("format") != KEYRING_FORMAT:
                raise ValueError(f"not an {KEYRING_FORMAT} file")
            keys = {str(k): bytes.fromhex(v) for k, v in body["links"].items()}
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            raise ConfigError(str(path), "--keys", f"not a key file: {exc}") from exc
        return cls(keys)

    @classmethod
    def from_run_key(cls, run_key: bytes) -> KeyRing:
        """Every link's key, derived on demand."""
        return cls({}, run_key)


def _mac(key: bytes, data_id: int, freshness: int | None, payload: bytes, bits: int) -> int:
    msg = data_id.to_bytes(2, "little")
    if freshness is not None:
        msg += (freshness % 2**32).to_bytes(4, "little")
    full = hmac.digest(key, msg + payload, hashlib.sha256)
    return int.from_bytes(full[: bits // 8], "little")


def mac16(key: bytes, data_id: int, freshness: int, payload: bytes) -> int:
    """The truncated MAC of ``payload`` (command bytes 1..5) for ``data_id`` and ``freshness``."""
    return _mac(key, data_id, freshness, payload, 16)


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


def _pair_id(source: int) -> int:
    return ids.LEADER_AUTH.can_id() if source == 0 else ids.VEHICLE_AUTH.can_id(source)


def pair_mac(key: bytes, source: int, tick: int, state: bytes, status: bytes) -> int:
    """The 48-bit MAC of a source's state pair (its two payloads) of ``tick`` (full)."""
    return _mac(key, _pair_id(source), tick, state + status, PAIR_MAC_BITS)


def authenticate_pair(
    key: bytes, source: int, tick: int, state: bytes, status: bytes
) -> LeaderAuth | VehicleAuth:
    """The authenticator frame of a state pair (payloads ``state``, ``status``) of ``tick``."""
    mac = pair_mac(key, source, tick, state, status)
    if source == 0:
        return LeaderAuth(tick % 65536, mac)
    return VehicleAuth(source, tick % 65536, mac)


def verify_pair(
    key: bytes, source: int, tick: int, state: bytes, status: bytes, mac: int
) -> bool:  # fmt: skip
    """Whether ``mac`` authenticates the pair of ``tick`` (full) of ``source``."""
    want = pair_mac(key, source, tick, state, status)
    return hmac.compare_digest(want.to_bytes(6, "little"), mac.to_bytes(6, "little"))


def hello_mac(key: bytes, hello: NodeHello) -> int:
    """The 32-bit MAC of a hello (its role, index, state and pid bytes)."""
    payload = bytes([hello.role, hello.index, hello.state, hello.pid])
    return _mac(key, ids.NODE_HELLO.can_id(), None, payload, HELLO_MAC_BITS)


def authenticate_hello(key: bytes, hello: NodeHello) -> NodeHello:
    """``hello`` with its MAC."""
    return replace(hello, mac=hello_mac(key, hello))


def verify_hello(key: bytes, hello: NodeHello) -> bool:
    """Whether ``hello`` carries its MAC."""
    want = hello_mac(key, hello).to_bytes(4, "little")
    return hmac.compare_digest(want, hello.mac.to_bytes(4, "little"))


def start_auth(key: bytes, start_payload: bytes) -> RunStartAuth:
    """The authenticator of a ``RunStart`` payload (8 bytes)."""
    return RunStartAuth(
        _mac(key, ids.RUN_START.can_id(), None, start_payload, START_MAC_BITS)
    )  # fmt: skip


def verify_start(key: bytes, start_payload: bytes, auth: RunStartAuth) -> bool:
    """Whether ``auth`` authenticates the ``RunStart`` payload."""
    want = start_auth(key, start_payload).mac.to_bytes(8, "little")
    return hmac.compare_digest(want, auth.mac.to_bytes(8, "little"))
