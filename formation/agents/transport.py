"""How agents reach each other: Zenoh, peer to peer, on explicit endpoints (and ZeroMQ, for the benchmark).

A :class:`Transport` publishes bytes on a key and calls back on the keys it
subscribed to; that is all an agent needs. :class:`ZenohTransport` is the
product: every process is a Zenoh *peer* with multicast scouting and gossip
off, so links exist only where an endpoint was given (``--listen``,
``--connect``), and a listener on port 0 gets a free port from the operating
system (no race: nobody picks a number that another process may take first).
:class:`ZmqTransport` runs the same agents over ZeroMQ PUB/SUB, for
``benchmarks/bench_agents.py``'s comparison only.

Security (:func:`check_endpoints`): a process listens on loopback unless told
otherwise; listening or connecting off loopback needs TLS with mutual
authentication (``tls/`` endpoints and a :class:`~formation.agents.certificates.HostCertificate`),
or an explicit ``insecure=True`` (``--insecure``). With TLS, Zenoh accepts no
other protocol, and a peer without a certificate signed by the formation's CA
cannot open a link.

Endpoints are written as Zenoh locators, ``tcp/127.0.0.1:7447``,
``tls/198.18.0.1:7447``, ``[::1]`` in brackets.
"""

from __future__ import annotations

import ipaddress
import json
import math
import queue
import threading
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence

from .certificates import HostCertificate
from .errors import InsecureListenError, TransportError

TRANSPORTS = ("zenoh", "zmq")
LOOPBACK_LISTEN = "tcp/127.0.0.1:0"  #: a free port on loopback: where an agent listens unless told otherwise


def parse_endpoint(endpoint: str) -> tuple[str, str, int]:
    """``(protocol, host, port)`` of ``tcp/HOST:PORT`` or ``tls/HOST:PORT`` (IPv6 hosts in brackets).

    Raises:
        TransportError: another protocol, or no port.
    """
    protocol, _, address = endpoint.partition("/")
    if protocol not in ("tcp", "tls") or not address:
        raise TransportError(f"endpoint {endpoint!r}: expected tcp/HOST:PORT or tls/HOST:PORT")
    host, _, port = address.rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not host or not port.isdigit() or int(port) > 65535:
        raise TransportError(f"endpoint {endpoint!r}: expected tcp/HOST:PORT or tls/HOST:PORT with a port 0-65535")
    return protocol, host, int(port)


def is_loopback(host: str) -> bool:
    """127.0.0.0/8, ::1 or ``localhost``."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_endpoints(listen: Sequence[str], connect: Sequence[str], tls: HostCertificate | None, insecure: bool) -> None:
    """Refuse a link off loopback that is not TLS with mutual authentication, unless ``insecure``.

    Raises:
        TransportError: a malformed endpoint, or a ``tls/`` endpoint without certificates.
        InsecureListenError: off loopback without TLS (the message says what to add).
    """
    for role, endpoints in (("listen on", listen), ("connect to", connect)):
        for endpoint in endpoints:
            protocol, host, _ = parse_endpoint(endpoint)
            if protocol == "tls" and tls is None:
                raise TransportError(f"cannot {role} {endpoint}: a tls/ endpoint needs certificates (--tls DIR)")
            if is_loopback(host) or insecure:
                continue
            if protocol != "tls" or tls is None:
                raise InsecureListenError(
                    f"refusing to {role} {endpoint}: off loopback an agent needs TLS with mutual authentication "
                    "(a tls/ endpoint and --tls DIR, see formation-agents --make-certificates), or --insecure"
                )


class Transport(ABC):
    """Publish bytes on keys, call back on subscribed keys; the agents' only view of the network.

    Attributes:
        name: ``"zenoh"`` or ``"zmq"``.
        connects_at_open: True if every link a process starts must be known when it opens
            (Zenoh); False if it binds first and connects later (ZeroMQ).
    """

    name: str
    connects_at_open: bool

    @abstractmethod
    def open(self, listen: Sequence[str], connect: Sequence[str]) -> list[str]:
        """Listen and connect; the endpoints this process listens on, ports resolved.

        Raises:
            TransportError: a port in use, or an endpoint that cannot be used.
        """

    def connect(self, endpoints: Sequence[str]) -> None:
        """Connect to more endpoints after :meth:`open` (ZeroMQ only)."""
        if endpoints:
            raise TransportError(f"{self.name}: every endpoint must be given when the transport opens")

    @abstractmethod
    def publisher(self, key: str, *, reliable: bool = True) -> Callable[[bytes], None]:
        """A function that publishes one payload on ``key``.

        ``reliable``: block rather than drop when the link is congested (records, and every
        message in lockstep); otherwise the newest message wins and an old one may be dropped.
        """

    @abstractmethod
    def subscribe(self, key: str) -> None:
        """Receive the messages published on ``key`` (see :meth:`receive`)."""

    @abstractmethod
    def receive(self) -> list[bytes]:
        """Every payload received since the last call, on every subscribed key, in order of arrival per key."""

    @abstractmethod
    def wait(self, timeout: float) -> None:
        """Until a message is there to :meth:`receive` (at once if one is), or ``timeout`` s."""

    @abstractmethod
    def close(self) -> None:
        """Close every link (idempotent)."""

    @property
    @abstractmethod
    def subscriptions(self) -> tuple[str, ...]:
        """The keys subscribed to, in order (what a test checks an agent listens to)."""


def make_transport(name: str, *, tls: HostCertificate | None = None, insecure: bool = False) -> Transport:
    """The transport called ``name`` (:data:`TRANSPORTS`).

    Raises:
        TransportError: an unknown name, or ZeroMQ asked to use TLS.
    """
    if name == "zenoh":
        return ZenohTransport(tls=tls, insecure=insecure)
    if name == "zmq":
        if tls is not None:
            raise TransportError("the zmq transport (for the benchmark) has no TLS; use zenoh")
        return ZmqTransport(insecure=insecure)
    raise TransportError(f"unknown transport {name!r}; valid: {', '.join(repr(t) for t in TRANSPORTS)}")


class ZenohTransport(Transport):
    """A Zenoh peer on explicit endpoints: no multicast scouting, no gossip.

    Args:
        tls: this host's certificate, key and the CA's certificate: every link is then
            TLS with mutual authentication, and no other protocol is accepted.
        insecure: allow plain TCP off loopback.
    """

    name = "zenoh"
    connects_at_open = True

    def __init__(self, *, tls: HostCertificate | None = None, insecure: bool = False) -> None:
        self.tls = tls
        self.insecure = insecure
        self.peer = None
        self._subscribers: list = []
        self._keys: list[str] = []
        self._lock = threading.Lock()
        # Every subscription's samples, in order of arrival. Zenoh calls its put, a C function,
        # on the thread that read the message: no Python frame runs there, and a loop blocked
        # in wait() (its get) wakes at once.
        self._arrived: queue.SimpleQueue = queue.SimpleQueue()
        self._taken: list = []  # what wait() took out of the queue to wake up

    def config(self, listen: Sequence[str], connect: Sequence[str]):
        """The ``zenoh.Config`` of a peer on these endpoints."""
        import zenoh

        config = zenoh.Config()
        values = {
            "mode": "peer",
            "listen/endpoints": list(listen),
            "connect/endpoints": list(connect),
            "scouting/multicast/enabled": False,  # links only where an endpoint says so
            "scouting/gossip/enabled": False,
            # a message is written to its link by the thread that publishes it, not handed to a
            # transmission thread (half the CPU of a send, measured: bench_agents.py); it has no
            # priority queues, so QoS is off (every message of an agent is as urgent as the next)
            "transport/unicast/lowlatency": True,
            "transport/unicast/qos/enabled": False,
            # the admin space tells this process the port its port-0 listener got (read only)
            "adminspace/enabled": True,
            "adminspace/permissions/read": True,
            "adminspace/permissions/write": False,
        }
        if self.tls is not None:
            values["transport/link/protocols"] = ["tls"]
            values["transport/link/tls"] = {
                "root_ca_certificate": str(self.tls.ca),
                "listen_private_key": str(self.tls.key),
                "listen_certificate": str(self.tls.certificate),
                "connect_private_key": str(self.tls.key),
                "connect_certificate": str(self.tls.certificate),
                "enable_mtls": True,
                "verify_name_on_connect": True,
            }
        for key, value in values.items():
            config.insert_json5(key, json.dumps(value))
        return config

    def open(self, listen: Sequence[str], connect: Sequence[str]) -> list[str]:
        import zenoh

        check_endpoints(listen, connect, self.tls, self.insecure)
        try:
            self.peer = zenoh.open(self.config(listen, connect))
        except zenoh.ZError as error:
            raise TransportError(_zenoh_reason(listen, str(error))) from None
        return self.listening()

    def listening(self) -> list[str]:
        """The endpoints this peer listens on, from its admin space."""
        zid = self.peer.info.zid()
        for reply in self.peer.get(f"@/{zid}/peer"):
            if reply.ok is not None:
                return list(json.loads(reply.ok.payload.to_bytes()).get("locators", []))
        return []

    def publisher(self, key: str, *, reliable: bool = True):
        import zenoh

        publisher = self.peer.declare_publisher(
            key,
            congestion_control=zenoh.CongestionControl.BLOCK if reliable else zenoh.CongestionControl.DROP,
            express=True,  # no batching: a sample's message leaves at once
        )
        return lambda payload: publisher.put(payload)

    def subscribe(self, key: str) -> None:
        import zenoh

        handler = zenoh.handlers.Callback(self._arrived.put, indirect=False)  # (indirect: a thread of its own)
        self._subscribers.append(self.peer.declare_subscriber(key, handler))
        self._keys.append(key)

    def receive(self) -> list[bytes]:
        arrived, taken = self._arrived, self._taken
        out = [sample.payload.to_bytes() for sample in taken]
        taken.clear()
        while not arrived.empty():
            out.append(arrived.get_nowait().payload.to_bytes())
        return out

    def wait(self, timeout: float) -> None:
        if self._taken or not self._arrived.empty():
            return
        try:
            self._taken.append(self._arrived.get(timeout=max(timeout, 0.0)))
        except queue.Empty:
            pass

    @property
    def subscriptions(self) -> tuple[str, ...]:
        return tuple(self._keys)

    def close(self) -> None:
        with self._lock:
            peer, self.peer = self.peer, None
        if peer is not None:
            try:
                peer.close()
            except Exception:  # noqa: BLE001 - a peer closing while the process ends may already be gone
                pass


def _zenoh_reason(listen: Sequence[str], text: str) -> str:
    """One line from a Zenoh error (its source locations dropped)."""
    if "Address already in use" in text:
        return f"cannot listen on {', '.join(listen)}: the address is already in use (another process has that port)"
    if "Cannot assign requested address" in text:
        return f"cannot listen on {', '.join(listen)}: no interface of this host has that address"
    return "zenoh: " + text.split(" at /")[0].strip()


class ZmqTransport(Transport):
    """ZeroMQ PUB/SUB with the same keys, for the benchmark's comparison (loopback, no TLS).

    One PUB socket bound on a free port, one SUB socket connected to the peers it must
    hear; a message is the key, a zero byte and the payload (a SUB socket filters by
    prefix, so the zero byte keeps ``a/1`` from matching ``a/10``).
    """

    name = "zmq"
    connects_at_open = False

    def __init__(self, *, insecure: bool = False) -> None:
        self.insecure = insecure
        self._context = None
        self._pub = None
        self._sub = None
        self._poller = None
        self._keys: list[str] = []
        self._send_lock = threading.Lock()

    def open(self, listen: Sequence[str], connect: Sequence[str]) -> list[str]:
        import zmq

        check_endpoints(listen, connect, None, self.insecure)
        self._context = zmq.Context()
        self._pub = self._context.socket(zmq.PUB)
        self._pub.setsockopt(zmq.SNDHWM, 0)  # never drop (the newest-wins rule is the receiver's)
        self._pub.setsockopt(zmq.LINGER, 0)
        self._sub = self._context.socket(zmq.SUB)
        self._sub.setsockopt(zmq.RCVHWM, 0)
        self._sub.setsockopt(zmq.LINGER, 0)
        self._poller = zmq.Poller()
        self._poller.register(self._sub, zmq.POLLIN)
        bound = []
        for endpoint in listen:
            _, host, port = parse_endpoint(endpoint)
            try:
                if port:
                    self._pub.bind(f"tcp://{host}:{port}")
                    bound.append(endpoint)
                else:
                    bound.append(f"tcp/{host}:{self._pub.bind_to_random_port(f'tcp://{host}')}")
            except zmq.ZMQError as error:
                raise TransportError(f"cannot listen on {endpoint}: {error}") from None
        self.connect(connect)
        return bound

    def connect(self, endpoints: Sequence[str]) -> None:
        check_endpoints((), endpoints, None, self.insecure)
        for endpoint in endpoints:
            _, host, port = parse_endpoint(endpoint)
            self._sub.connect(f"tcp://{host}:{port}")

    def publisher(self, key: str, *, reliable: bool = True):
        prefix = key.encode() + b"\0"
        pub, lock = self._pub, self._send_lock

        def send(payload: bytes) -> None:
            with lock:  # a zmq socket belongs to one thread at a time
                pub.send(prefix + payload)

        return send

    def subscribe(self, key: str) -> None:
        import zmq

        self._sub.setsockopt(zmq.SUBSCRIBE, key.encode() + b"\0")
        self._keys.append(key)

    @property
    def subscriptions(self) -> tuple[str, ...]:
        return tuple(self._keys)

    def receive(self) -> list[bytes]:
        import zmq

        out = []
        while True:
            try:
                frame = self._sub.recv(zmq.NOBLOCK)
            except zmq.Again:
                return out
            out.append(frame[frame.index(b"\0") + 1 :])

    def wait(self, timeout: float) -> None:
        # returns as soon as a message is there; ZeroMQ counts whole ms (0 would not wait at all, and spin)
        self._poller.poll(max(1, math.ceil(timeout * 1e3)))

    def close(self) -> None:
        if self._context is None:
            return
        context, self._context = self._context, None
        self._pub.close(0)
        self._sub.close(0)
        context.term()
