"""A meshcat server that listens on one address (127.0.0.1 by default), on free ports.

meshcat's own ``meshcat-server`` (``meshcat.servers.zmqserver``) serves its web
page with tornado's ``app.listen(port)``, i.e. on every interface (0.0.0.0 and
::), from port 7000 upwards. :class:`LocalBridge` keeps meshcat's bridge (the
scene tree it replays to each new browser, its zmq command handling and its
static export) and changes where it listens (the web server and the zmq REP
socket are both bound to ``host`` on ports the operating system picks) and
the order of its replay to a new page (the animation last).

:class:`MeshcatServer` runs it as a subprocess (``python -m
formation.viz.server``), so that tornado's loop never competes with the
simulation for the interpreter. The subprocess exits when its parent closes
its stdin, which also happens when the parent dies.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import warnings
from pathlib import Path

from ..errors import FormationError

__all__ = ["DEFAULT_HOST", "LocalBridge", "MeshcatServer", "ViewerError", "main"]

#: Where the viewer listens unless told otherwise: loopback only.
DEFAULT_HOST = "127.0.0.1"

#: The zmq command (ours, not meshcat's) that answers the number of connected browsers.
CLIENTS_COMMAND = b"formation:clients"
#: Ours too: ``[BATCH_COMMAND, payload]``, the payload being meshcat commands, each as three
#: length-prefixed parts (type, path, data; :func:`pack_batch`), handled in order with one reply:
#: one round trip (and one zmq frame) per frame of the stream instead of one per node.
BATCH_COMMAND = b"formation:batch"


class ViewerError(FormationError):
    """The meshcat viewer cannot be started or stopped answering."""


def url_host(host: str) -> str:
    """``host`` as it appears in a URL (IPv6 literals in brackets)."""
    return f"[{host}]" if ":" in host and not host.startswith("[") else host


def _bridge_class():
    # meshcat (and tornado, zmq) are imported only in the server process.
    import tornado.httpserver
    import tornado.ioloop
    import tornado.netutil
    import zmq
    from meshcat.servers.tree import SceneTree, walk
    from zmq.eventloop.zmqstream import ZMQStream

    with warnings.catch_warnings():  # pyzmq's deprecation of zmq.eventloop.ioloop, imported by meshcat
        warnings.simplefilter("ignore", DeprecationWarning)
        from meshcat.servers.zmqserver import ZMQWebSocketBridge

    class _LocalBridge(ZMQWebSocketBridge):
        """meshcat's ``ZMQWebSocketBridge``, bound to ``host`` only, on free ports."""

        def __init__(self, host: str = DEFAULT_HOST, port: int = 0, zmq_port: int = 0) -> None:
            # Everything ZMQWebSocketBridge.__init__ sets, without its listen-on-all-interfaces.
            self.host = host
            self.websocket_pool = set()
            self.app = self.make_app()
            self.ioloop = tornado.ioloop.IOLoop.current()
            socket = self.context.socket(zmq.REP)
            socket.setsockopt(zmq.LINGER, 0)
            if ":" in host:
                socket.setsockopt(zmq.IPV6, 1)
            base = f"tcp://{url_host(host)}"
            if zmq_port:
                socket.bind(f"{base}:{zmq_port}")
            else:
                zmq_port = socket.bind_to_random_port(base)
            self.zmq_socket = socket
            self.zmq_stream = ZMQStream(socket)
            self.zmq_stream.on_recv(self.handle_zmq)
            self.zmq_url = f"{base}:{zmq_port}"
            sockets = tornado.netutil.bind_sockets(port, address=host)
            self.http_server = tornado.httpserver.HTTPServer(self.app)
            self.http_server.add_sockets(sockets)
            self.fileserver_port = sockets[0].getsockname()[1]
            self.web_url = f"http://{url_host(host)}:{self.fileserver_port}/static/"
            self.tree = SceneTree()

        def send_scene(self, websocket):
            """meshcat's replay of the scene to a new page, with the animation last, after the objects it moves.

            meshcat keeps the animation on the tree's root, which its walk visits first: a page
            connecting after a run got the replay before the floor, the camera and the robots.
            """
            animations = []
            for node in walk(self.tree):
                for message in (node.object, *node.properties, node.transform):
                    if message is not None:
                        websocket.write_message(message, binary=True)
                if node.animation is not None:
                    animations.append(node.animation)
            for message in animations:
                websocket.write_message(message, binary=True)

        def handle_zmq(self, frames):
            if frames and frames[0] == CLIENTS_COMMAND:
                self.zmq_socket.send(str(len(self.websocket_pool)).encode())
                return
            if frames and frames[0] == BATCH_COMMAND and len(frames) == 2:
                self.zmq_socket.send(handle_batch(self, super().handle_zmq, unpack_batch(frames[1])))
                return
            super().handle_zmq(frames)

    return _LocalBridge


class _Replies:
    def __init__(self) -> None:
        self.replies: list[bytes] = []

    def send(self, data: bytes) -> None:
        self.replies.append(data)


def pack_batch(frames) -> bytes:
    """(type, path, data, type, path, data, ...) as one byte string: a 4-byte big-endian length before each part."""
    return b"".join(len(f).to_bytes(4, "big") + f for f in frames)


def unpack_batch(payload: bytes) -> list[bytes]:
    frames, k = [], 0
    while k + 4 <= len(payload):
        n = int.from_bytes(payload[k : k + 4], "big")
        frames.append(payload[k + 4 : k + 4 + n])
        k += 4 + n
    return frames


def handle_batch(bridge, handle, frames) -> bytes:
    """Run ``handle`` (meshcat's ``handle_zmq``) on each command of a batch; ``b"ok"`` or the first error."""
    if len(frames) % 3:
        return b"error: a batch holds (type, path, data) triples"
    socket, bridge.zmq_socket = bridge.zmq_socket, _Replies()
    try:
        for k in range(0, len(frames), 3):
            handle(frames[k : k + 3])
        errors = [r for r in bridge.zmq_socket.replies if r != b"ok"]
    finally:
        bridge.zmq_socket = socket
    return errors[0] if errors else b"ok"


def LocalBridge(host: str = DEFAULT_HOST, port: int = 0, zmq_port: int = 0):
    """meshcat's bridge listening on ``host`` only; must be created inside a running asyncio loop."""
    return _bridge_class()(host, port, zmq_port)


class MeshcatServer:
    """A :class:`LocalBridge` in a subprocess.

    Attributes:
        host: the address both sockets are bound to.
        zmq_url: where :class:`formation.viz.window.ZmqWindow` sends commands.
        web_url: the page to open in a browser.
        process: the ``subprocess.Popen`` of the server.

    Raises:
        ViewerError: the server did not start (its error output is in the message).
    """

    def __init__(self, host: str = DEFAULT_HOST, *, port: int = 0, timeout: float = 20.0) -> None:
        self.host = host
        self._log = tempfile.TemporaryFile()
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        env["PYTHONUNBUFFERED"] = "1"
        self.process = subprocess.Popen(
            [sys.executable, "-m", "formation.viz.server", "--host", host, "--port", str(port)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._log,
            env=env,
            start_new_session=True,  # Ctrl-C goes to the run, which then closes the server
        )
        lines: dict[str, str] = {}
        reader = threading.Thread(target=self._read_urls, args=(lines,), daemon=True)
        reader.start()
        reader.join(timeout)
        if "zmq_url" not in lines or "web_url" not in lines:
            self.close()
            raise ViewerError(
                f"the meshcat server did not start on {host} within {timeout:g} s: {self._log_tail() or 'no output'}"
            )
        self.zmq_url = lines["zmq_url"]
        self.web_url = lines["web_url"]

    def _read_urls(self, lines: dict[str, str]) -> None:
        assert self.process.stdout is not None
        for raw in self.process.stdout:
            key, _, value = raw.decode("utf-8", "replace").strip().partition("=")
            if key in ("zmq_url", "web_url"):
                lines[key] = value
            if len(lines) == 2:
                return

    def _log_tail(self, limit: int = 2000) -> str:
        try:
            self._log.seek(0)
            return self._log.read().decode("utf-8", "replace").strip()[-limit:]
        except (OSError, ValueError):
            return ""

    @property
    def pid(self) -> int:
        return self.process.pid

    def alive(self) -> bool:
        return self.process.poll() is None

    def close(self, timeout: float = 5.0) -> None:
        """Stop the server (closing its stdin; then SIGTERM, then SIGKILL)."""
        if self.process.poll() is None:
            try:
                if self.process.stdin is not None:
                    self.process.stdin.close()
                self.process.wait(timeout)
            except (OSError, subprocess.TimeoutExpired):
                self.process.terminate()
                try:
                    self.process.wait(timeout)
                except subprocess.TimeoutExpired:
                    self.process.kill()
                    self.process.wait()
        for stream in (self.process.stdin, self.process.stdout):
            try:
                if stream is not None:
                    stream.close()
            except OSError:
                pass
        try:
            self._log.close()
        except OSError:
            pass

    def __enter__(self) -> MeshcatServer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:  # a forgotten server must not outlive its owner
        try:
            if self.process.poll() is None:
                self.process.kill()
        except Exception:  # noqa: BLE001 (interpreter shutdown)
            pass


def _exit_when_stdin_closes() -> None:
    try:
        while sys.stdin.buffer.read(4096):
            pass
    except (OSError, ValueError):
        pass
    os._exit(0)


def main(argv=None) -> int:
    """``python -m formation.viz.server [--host H] [--port P]``: print ``zmq_url=`` and ``web_url=``, then serve."""
    parser = argparse.ArgumentParser(description="meshcat server bound to one address (default 127.0.0.1)")
    parser.add_argument("--host", default=DEFAULT_HOST)
    parser.add_argument("--port", type=int, default=0, help="web port (0: a free one)")
    parser.add_argument("--zmq-port", type=int, default=0, help="zmq port (0: a free one)")
    parser.add_argument("--no-stdin-watch", action="store_true", help="keep serving when stdin closes")
    args = parser.parse_args(argv)
    import asyncio  # here: the modules that import this one for ViewerError and its constants need no event loop

    async def serve() -> None:
        bridge = LocalBridge(args.host, args.port, args.zmq_port)
        print(f"zmq_url={bridge.zmq_url}", flush=True)
        print(f"web_url={bridge.web_url}", flush=True)
        await asyncio.Event().wait()

    if not args.no_stdin_watch:
        threading.Thread(target=_exit_when_stdin_closes, daemon=True).start()
    try:
        asyncio.run(serve())
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
