"""The agents' wire format, version 1: key expressions and binary payloads (docs/agents.md).

Every message starts with one 32-byte header, little-endian::

    offset  size  field
    0       2     magic b"FM"
    2       1     version (1)
    3       1     kind: 1 state, 2 reference, 3 records, 4 status
    4       8     scenario hash (:func:`scenario_hash`)
    12      2     sender: robot index in the scenario's robot order, 0xFFFF the launcher
    14      2     flags (0; reserved)
    16      8     sample index k (int64)
    24      8     sent at, ns since the Unix epoch (CLOCK_REALTIME, int64)

and its body by kind:

* **state** (robot → its neighbours, every sample): ``nq`` u16, ``nv`` u16,
  then ``q`` (nq float64, rad or m) and ``v`` (nv float64, rad/s or m/s): the
  measured state of sample k.
* **reference** (parent → its children, tracking only): ``nv`` u16, then
  ``q̇_p`` and ``q̈_p`` (nv float64 each): the message it computed at sample k.
* **records** (robot → launcher, in batches): ``rows`` u32, ``width`` u32, then
  rows × width float64, row-major; the rows are samples k, k + e, k + 2e, ...
  (e = ``simulation.record_every``), their columns :class:`formation.agents.records.RecordLayout`.
* **status** (every agent and the launcher, as a heartbeat): UTF-8 JSON.

Sizes are per robot, from its model (``nq`` may differ from ``nv``). A
receiver refuses a message of another magic or version, and one whose hash is
not its own scenario's (:class:`ScenarioMismatchError`, one line).

Keys (Zenoh key expressions; ``prefix`` is ``formation`` unless told otherwise)::

    <prefix>/robot/<name>/state
    <prefix>/robot/<name>/reference
    <prefix>/robot/<name>/records
    <prefix>/robot/<name>/status
    <prefix>/launcher/status

A robot's name is percent-encoded outside ``[A-Za-z0-9_.-]`` (a key
expression reserves ``/ * $ ? #``).

>>> wire = Wire(b"\\x01" * 8, ("1", "2"))
>>> message = wire.decode(wire.state(0, 5, [0.1, 0.2], [0.0, 1.0]))
>>> message.sender, message.sample, message.q.tolist()
('1', 5, [0.1, 0.2])
"""

from __future__ import annotations

import hashlib
import json
import struct
import time
from collections.abc import Sequence
from typing import NamedTuple
from urllib.parse import quote

import numpy as np

from ..file_digest import content_digest
from .errors import ScenarioMismatchError, WireFormatError

VERSION = 1
MAGIC = b"FM"
STATE, REFERENCE, RECORDS, STATUS = 1, 2, 3, 4
KINDS = {STATE: "state", REFERENCE: "reference", RECORDS: "records", STATUS: "status"}
LAUNCHER = 0xFFFF  #: the sender index of the launcher

_HEADER = struct.Struct("<2sBB8sHHqq")
HEADER_SIZE = _HEADER.size  # 32
_SIZES2 = struct.Struct("<HH")
_SIZE1 = struct.Struct("<H")
_TABLE = struct.Struct("<II")
_F64 = np.dtype("<f8")


def scenario_hash(scenario) -> bytes:
    """8 bytes that differ between any two scenarios that would run differently.

    The SHA-256 of the scenario's values (``Scenario.to_dict``) without what does not
    change the run (its file path, description and outputs), with each URDF path
    replaced by the file's own SHA-256: two hosts whose checkouts live in different
    folders agree, two URDFs that differ do not.
    """
    data = scenario.to_dict()
    for key in ("file", "description", "outputs"):
        data.pop(key, None)
    for robot in data.get("robots", []):
        digest = content_digest(robot.get("urdf") or "")
        if digest is not None:
            robot["urdf"] = digest
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(f"formation-agents/{VERSION}\n{text}".encode()).digest()[:8]


def robot_key(prefix: str, name: str, kind: str) -> str:
    """``<prefix>/robot/<name>/<kind>``, the name percent-encoded."""
    return f"{prefix}/robot/{quote(name, safe='-_.')}/{kind}"


def launcher_key(prefix: str) -> str:
    """``<prefix>/launcher/status``."""
    return f"{prefix}/launcher/status"


class Message(NamedTuple):
    """One decoded message (a named tuple: made at every arrival, it must cost little).

    Attributes:
        kind: ``"state"``, ``"reference"``, ``"records"`` or ``"status"``.
        sender: the robot's name, or ``"launcher"``.
        sample: k.
        sent_ns: when it was sent, ns since the epoch.
        q, v: a state's (nq,), (nv,); a reference's ``q̇_p``, ``q̈_p`` (nv,) each (read-only views
            of the payload).
        table: a records batch, (rows, width).
        status: a status message's JSON values.
    """

    kind: str
    sender: str
    sample: int
    sent_ns: int
    q: np.ndarray | None = None
    v: np.ndarray | None = None
    table: np.ndarray | None = None
    status: dict | None = None


class Wire:
    """Encode and decode the messages of one scenario.

    Args:
        hash: :func:`scenario_hash` of the scenario every agent runs.
        robot_names: the scenario's robots, in order (a sender is its index).
    """

    def __init__(self, hash: bytes, robot_names: Sequence[str]) -> None:
        if len(hash) != 8:
            raise ValueError("a scenario hash has 8 bytes")
        self.hash = bytes(hash)
        self.robot_names = tuple(robot_names)
        self._index = {name: k for k, name in enumerate(self.robot_names)}

    def sender_index(self, name: str | None) -> int:
        return LAUNCHER if name is None else self._index[name]

    def _header(self, kind: int, sender: int, sample: int, sent_ns: int | None) -> bytes:
        return _HEADER.pack(MAGIC, VERSION, kind, self.hash, sender, 0, sample, time.time_ns() if sent_ns is None else sent_ns)

    def state(self, sender: int, sample: int, q, v, sent_ns: int | None = None) -> bytes:
        q, v = np.ascontiguousarray(q, dtype=_F64), np.ascontiguousarray(v, dtype=_F64)
        return b"".join((self._header(STATE, sender, sample, sent_ns), _SIZES2.pack(q.size, v.size), q.tobytes(), v.tobytes()))

    def reference(self, sender: int, sample: int, velocity, acceleration, sent_ns: int | None = None) -> bytes:
        a, b = np.ascontiguousarray(velocity, dtype=_F64), np.ascontiguousarray(acceleration, dtype=_F64)
        return b"".join((self._header(REFERENCE, sender, sample, sent_ns), _SIZE1.pack(a.size), a.tobytes(), b.tobytes()))

    def records(self, sender: int, first_sample: int, table: np.ndarray) -> bytes:
        table = np.ascontiguousarray(table, dtype=_F64)
        rows, width = table.shape
        return b"".join((self._header(RECORDS, sender, first_sample, None), _TABLE.pack(rows, width), table.tobytes()))

    def status(self, sender: int, sample: int, values: dict) -> bytes:
        return self._header(STATUS, sender, sample, None) + json.dumps(values, separators=(",", ":")).encode()

    def decode(self, payload: bytes) -> Message:
        """The message in ``payload``.

        Raises:
            WireFormatError: not this format, another version, or a body of the wrong size.
            ScenarioMismatchError: the sender runs another scenario.
        """
        if not isinstance(payload, bytes):
            payload = bytes(payload)
        if len(payload) < HEADER_SIZE:
            raise WireFormatError(f"a message of {len(payload)} bytes is shorter than the {HEADER_SIZE}-byte header")
        magic, version, kind, digest, sender, _flags, sample, sent_ns = _HEADER.unpack_from(payload)
        if magic != MAGIC:
            raise WireFormatError(f"a message that is not of the formation agents' wire format (magic {magic!r})")
        if version != VERSION:
            raise WireFormatError(f"a message of wire format version {version}; this agent speaks version {VERSION}")
        if sender == LAUNCHER:
            name = "launcher"
        elif sender < len(self.robot_names):
            name = self.robot_names[sender]
        else:
            raise WireFormatError(f"a message from robot index {sender}; the scenario has {len(self.robot_names)} robots")
        if digest != self.hash:
            who = "the launcher" if sender == LAUNCHER else f"robot {name!r}"
            raise ScenarioMismatchError(
                f"{who} runs another scenario (hash {digest.hex()}, this one {self.hash.hex()}): every agent must be "
                "started with the same scenario file, URDFs and --duration"
            )
        try:
            if kind == STATE:
                nq, nv = _SIZES2.unpack_from(payload, HEADER_SIZE)
                values = np.frombuffer(payload, _F64, nq + nv, HEADER_SIZE + _SIZES2.size)  # read-only: bytes
                return Message("state", name, sample, sent_ns, values[:nq], values[nq:])
            if kind == REFERENCE:
                (nv,) = _SIZE1.unpack_from(payload, HEADER_SIZE)
                values = np.frombuffer(payload, _F64, 2 * nv, HEADER_SIZE + _SIZE1.size)
                return Message("reference", name, sample, sent_ns, values[:nv], values[nv:])
            body = memoryview(payload)[HEADER_SIZE:]
            if kind == RECORDS:
                rows, width = _TABLE.unpack_from(body)
                table = np.frombuffer(body, _F64, rows * width, _TABLE.size).reshape(rows, width)
                return Message("records", name, sample, sent_ns, table=table)
            if kind == STATUS:
                return Message("status", name, sample, sent_ns, status=json.loads(bytes(body).decode()))
        except (struct.error, ValueError) as error:
            raise WireFormatError(f"a {KINDS.get(kind, kind)} message from {name!r} of the wrong size: {error}") from None
        raise WireFormatError(f"a message of unknown kind {kind} from {name!r}")
