"""Where meshcat commands go: a live server over zmq, or a recorder for ``replay.html``."""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np

from .server import BATCH_COMMAND, CLIENTS_COMMAND, ViewerError, pack_batch


def _frames(command) -> list[bytes]:
    """A meshcat command as the three zmq frames meshcat's ``ViewerWindow.send`` sends."""
    import umsgpack

    data = command.lower()
    return [data["type"].encode("utf-8"), data["path"].encode("utf-8"), umsgpack.packb(data)]


class ZmqWindow:
    """A meshcat ``ViewerWindow`` for our server (:mod:`formation.viz.server`): batched, with timeouts.

    meshcat's own window sends one command and waits for its "ok": a frame
    of N node transforms costs N round trips and, for a thread sharing the
    interpreter with the simulation, N hand-overs of the GIL. This one
    collects commands and sends them as one ``formation:batch`` request when
    :meth:`flush` is called (by :class:`SceneView` once per frame) or the
    batch grows large. It raises :class:`ViewerError` when the server does
    not answer within ``timeout`` seconds, and stays broken after that.
    ``meshcat.Visualizer(window=ZmqWindow(...))`` draws through it.
    """

    MAX_BATCH_COMMANDS = 512
    MAX_BATCH_BYTES = 8 * 2**20

    def __init__(self, zmq_url: str, web_url: str, *, timeout: float = 5.0) -> None:
        import zmq

        self._zmq = zmq
        self.zmq_url = zmq_url
        self.web_url = web_url
        self.timeout_ms = int(1000 * timeout)
        self.socket = zmq.Context.instance().socket(zmq.REQ)
        self.socket.setsockopt(zmq.LINGER, 0)
        if "[" in zmq_url:
            self.socket.setsockopt(zmq.IPV6, 1)
        self.socket.connect(zmq_url)
        self.broken: str = ""
        self._batch: list[bytes] = []
        self._batch_bytes = 0

    def _request(self, frames: Sequence[bytes]) -> bytes:
        if self.broken:
            raise ViewerError(self.broken)
        self.socket.send_multipart(list(frames))
        if not self.socket.poll(self.timeout_ms, self._zmq.POLLIN):
            self.broken = f"the meshcat server at {self.zmq_url} did not answer within {self.timeout_ms / 1000:g} s"
            raise ViewerError(self.broken)
        return self.socket.recv()

    def send_frames(self, frames: Sequence[bytes]) -> None:
        """Queue one meshcat command given as its (type, path, data) zmq frames."""
        self._batch.extend(frames)
        self._batch_bytes += sum(len(f) for f in frames)
        if len(self._batch) >= 3 * self.MAX_BATCH_COMMANDS or self._batch_bytes >= self.MAX_BATCH_BYTES:
            self.flush()

    def send(self, command) -> None:
        self.send_frames(_frames(command))

    def flush(self) -> None:
        """Send the queued commands (one request) and wait for the server's "ok"."""
        if not self._batch:
            return
        batch, self._batch, self._batch_bytes = self._batch, [], 0
        reply = self._request([BATCH_COMMAND, pack_batch(batch)])
        if reply != b"ok":
            raise ViewerError(f"meshcat rejected a command: {reply.decode('utf-8', 'replace')}")

    def get_scene(self) -> str:
        """meshcat's static export of the scene the server holds (``Visualizer.static_html``)."""
        self.flush()
        return self._request([b"get_scene"]).decode("utf-8")

    def clients(self) -> int:
        """How many browsers are connected."""
        self.flush()
        return int(self._request([CLIENTS_COMMAND]))

    def close(self) -> None:
        self.socket.close(0)


_TRANSFORM_HEAD = b"\x83\xa4type\xadset_transform\xa4path"
_FLOATS = np.dtype([("tag", "u1"), ("value", ">f8")])


def _pack_str(text: str) -> bytes:
    data = text.encode("utf-8")
    n = len(data)
    if n < 32:
        return bytes([0xA0 | n]) + data
    if n < 256:
        return b"\xd9" + bytes([n]) + data
    return b"\xda" + n.to_bytes(2, "big") + data


def pack_set_transform(path: str, matrix: np.ndarray) -> bytes:
    """``umsgpack.packb(SetTransform(matrix, path).lower())``, byte for byte, without umsgpack's Python loop."""
    values = np.empty(16, dtype=_FLOATS)
    values["tag"] = 0xCB
    values["value"] = np.asarray(matrix, dtype=float).T.reshape(16)
    return _TRANSFORM_HEAD + _pack_str(path) + b"\xa6matrix\xdc\x00\x10" + values.tobytes()


class _Reply:
    def __init__(self) -> None:
        self.last = b""

    def send(self, data: bytes) -> None:
        self.last = data


class RecordingWindow:
    """A meshcat ``ViewerWindow`` with no server: commands go into a scene tree kept here.

    It runs meshcat's own server code (``ZMQWebSocketBridge.handle_zmq``) on
    its own tree, so :meth:`get_scene` is exactly what a live server's
    ``Visualizer.static_html()`` would return for the same commands.
    """

    web_url = ""

    def __init__(self) -> None:
        import_meshcat()
        from meshcat.servers.tree import SceneTree

        self.tree = SceneTree()
        self.websocket_pool: set = set()
        self.zmq_socket = _Reply()
        self.commands = 0

    def forward_to_websockets(self, frames) -> None:  # no browsers here
        pass

    def _handle(self, frames: Sequence[bytes]) -> bytes:
        from meshcat.servers.zmqserver import ZMQWebSocketBridge

        ZMQWebSocketBridge.handle_zmq(self, list(frames))
        return self.zmq_socket.last

    def send(self, command) -> None:
        reply = self._handle(_frames(command))
        if reply != b"ok":
            raise ViewerError(f"meshcat rejected a command: {reply.decode('utf-8', 'replace')}")
        self.commands += 1

    def get_scene(self) -> str:
        return self._handle([b"get_scene"]).decode("utf-8")

    def flush(self) -> bytes:
        return b"ok"

    def close(self) -> None:
        pass


def import_meshcat():
    """``import meshcat`` (its server modules too), without the DeprecationWarning pyzmq raises for them."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        import meshcat
        import meshcat.servers.zmqserver  # noqa: F401
    return meshcat


def visualizer(window):
    """``meshcat.Visualizer`` drawing through ``window`` (anything with meshcat's ``send(command)``)."""
    return import_meshcat().Visualizer(window=window)
