"""``LiveView``: a meshcat server (loopback only unless told otherwise), the formation scene in it, a stream, a replay.

The life of a live view, as ``formation-run`` uses it::

    with LiveView(host="127.0.0.1", speed=1.0, log=print, on_url=print) as live:
        observer = live.attach(scene, q0)       # server on free ports of host only; robots and
                                                # edges loaded; a MeshcatStream
        live.wait_for_browser(10.0)             # hold the run until a page is connected
        result = simulate(..., observers=[observer])
        live.finish()                           # play the rest if a browser watches
        live.show_replay(result)                # --keep-open: the finished run, looping
        live.serve_forever()                    # until Ctrl-C

Nothing in it can stop a run: a server that does not start is logged and
the run goes on without a live view, and a server that stops answering
mid-run only stops the stream.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping

import numpy as np

from .server import DEFAULT_HOST, MeshcatServer, ViewerError
from .stream import DEFAULT_FPS, MeshcatStream, StreamStats

__all__ = ["LIVE_NODE_LIMIT", "LiveView"]

#: Teams with more moving parts than this are not streamed (each part is one zmq request per frame).
LIVE_NODE_LIMIT = 2000


class LiveView:
    """A live meshcat view of one formation.

    Args:
        host: the address the server listens on (127.0.0.1: loopback only).
        speed: simulated seconds per wall second of the stream and of replays
            (``math.inf``: as fast as possible).
        fps: frames per simulated second of the stream.
        log: called with each message for the user (notes, warnings).
        on_url: called with the page's URL once the server is up.
        timeout: seconds a zmq request may take before the viewer counts as gone.
    """

    def __init__(
        self,
        *,
        host: str = DEFAULT_HOST,
        speed: float = 1.0,
        fps: float = DEFAULT_FPS,
        log: Callable[[str], None] | None = None,
        on_url: Callable[[str], None] | None = None,
        timeout: float = 5.0,
    ) -> None:
        self.host = host
        self.speed = float(speed)
        self.fps = float(fps)
        self.log = log or (lambda message: None)
        self.on_url = on_url
        self.timeout = timeout
        self.server: MeshcatServer | None = None
        self.window = None
        self.vis = None
        self.view = None
        self.stream: MeshcatStream | None = None

    @property
    def url(self) -> str:
        return self.server.web_url if self.server is not None else ""

    def start(self) -> str:
        """Start the server; returns the page's URL.

        Raises:
            ViewerError: meshcat is not installed or the server did not start.
        """
        if self.server is not None:
            return self.url
        from .window import ZmqWindow, import_meshcat, visualizer

        try:
            import_meshcat()  # this process draws; meshcat's server runs in MeshcatServer's process
        except ImportError as error:
            raise ViewerError(f"the live view needs meshcat: {error}; pip install meshcat") from None

        self.server = MeshcatServer(self.host)
        if self.host not in ("127.0.0.1", "::1", "localhost"):
            self.log(
                f"viewer: listening on {self.host}, not on loopback only: anyone who can reach it "
                "sees the scene and can send it commands (meshcat has no authentication)"
            )
        self.window = ZmqWindow(self.server.zmq_url, self.server.web_url, timeout=self.timeout)
        self.vis = visualizer(self.window)
        if self.on_url is not None:
            self.on_url(self.url)
        return self.url

    @property
    def started(self) -> bool:
        return self.server is not None

    def attach(self, scene, q0: Mapping[str, np.ndarray] | None = None, *, leader: str | None = None,
               leader_motion=None) -> MeshcatStream | None:
        """Load ``scene`` (a :class:`~formation.viz.scene.FormationScene`) and return the stream observer.

        A team that moves about (a robot on a root joint) is framed over the leader's reference:
        ``leader_motion``, the configurations of robot ``leader`` along it
        (:func:`formation.viz.framing.reference_bounds`); otherwise the scene at ``q0`` is framed.

        Starts the server if needed. Returns ``None`` (and logs why) when the
        server cannot start, the team is too large to stream or the scene
        could not be sent: the run then goes on without a live view.
        """
        from .meshes import MeshTable
        from .view import SceneView

        if scene.node_count > LIVE_NODE_LIMIT:
            self.log(
                f"live view off: {scene.node_count} moving parts exceed its limit of {LIVE_NODE_LIMIT} "
                "(the run's replay.html and result.npz are still written)"
            )
            return None
        try:
            self.start()
        except ViewerError as error:
            self.close()
            self.log(f"no live viewer: {error}; the run goes on without it (--no-viz silences this)")
            return None
        # the replay's compact meshes: a page loads them in a fraction of the time of the mesh files
        self.view = SceneView(scene, self.vis, meshes=MeshTable())
        bounds = None
        if self.view.poser.moving and leader is not None and leader_motion is not None:
            from .framing import reference_bounds

            bounds = reference_bounds(scene, self.view.poser, self.view._q0(q0), leader, leader_motion)
        try:
            for message in self.view.load(q0, bounds=bounds):
                self.log(message)
        except ViewerError as error:
            self.log(f"live view off: {error}")
            return None
        self.stream = MeshcatStream(self.view, fps=self.fps, speed=self.speed)
        return self.stream

    def clients(self) -> int:
        """Browsers connected now (0 if the server is gone)."""
        if self.window is None:
            return 0
        from .window import ZmqWindow

        busy = self.stream is not None and self.stream.running  # the sender thread owns self.window
        window = ZmqWindow(self.window.zmq_url, self.window.web_url, timeout=self.timeout) if busy else self.window
        try:
            return window.clients()
        except ViewerError:
            return 0
        finally:
            if busy:
                window.close()

    def wait_for_browser(self, timeout: float, *, poll: float = 0.05) -> bool:
        """Hold until a browser page is connected or ``timeout`` s have passed; ``True`` if one is.

        Call it after :meth:`attach` and before the run: the stream then plays
        at real time from the run's first frame on a page that is already
        there, instead of racing the page's load. The condition is the
        server's own count of connected websockets (one zmq round trip per
        ``poll`` s), so the hold ends as soon as the page connects, however
        long the browser took. ``timeout`` only bounds the hold when no page
        ever comes; ``math.inf`` waits until one does (or the server dies).
        """
        if self.window is None or self.server is None:
            return False
        deadline = time.monotonic() + timeout
        while True:
            if self.clients() > 0:
                return True
            if not self.server.alive() or time.monotonic() >= deadline:
                return False
            time.sleep(poll)

    def finish(self, *, wait: bool | None = None) -> StreamStats | None:
        """End the stream: play what is queued if ``wait`` (default: if a browser is connected).

        A ``KeyboardInterrupt`` while playing stops the playback only.
        """
        if self.stream is None:
            return None
        if wait is None:
            wait = self.clients() > 0
        if wait:
            remaining = self.stream.remaining()
            if remaining > 0.5:
                self.log(f"viewer: playing the last {remaining:.1f} s of the run in the browser (Ctrl-C to stop)")
        try:
            stats = self.stream.finish(wait=wait)
        except KeyboardInterrupt:
            stats = self.stream.stats
        if stats.error:
            self.log(f"viewer: streaming stopped early: {stats.error}")
        return stats

    def show_replay(self, result, *, loop: bool = True) -> int:
        """Play a recorded run (a :class:`~formation.results.SimulationResult`) in the live view.

        Returns the number of animation frames.
        """
        if self.view is None:
            return 0
        if self.stream is not None:
            self.stream.stop()
        from .motion import animation_fps

        self.view.frame_motion(result.time, result.q)  # a team on moving roots: framed over the run it replays
        fps = animation_fps(self.view.scene, float(result.time[-1] - result.time[0]) if len(result.time) else 0.0)
        speed = self.speed if math.isfinite(self.speed) else 10.0
        animation, frames = self.view.animation(result.time, result.q, result.residual, fps=fps, speed=speed)
        if frames:
            self.vis.set_animation(animation, play=True, repetitions=math.inf if loop else 1)
            self.window.flush()
        return frames

    def serve_forever(self, poll: float = 0.5) -> None:
        """Keep the server up until Ctrl-C (returns then) or until the server dies."""
        try:
            while self.server is not None and self.server.alive():
                time.sleep(poll)
        except KeyboardInterrupt:
            return

    def close(self) -> None:
        if self.stream is not None:
            self.stream.stop()
        if self.window is not None:
            self.window.close()
            self.window = None
        if self.server is not None:
            self.server.close()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
