"""``MeshcatStream``: a simulate observer that streams the run to the browser without slowing it.

The observer runs in the simulation loop and does almost nothing: at most
``fps`` times per simulated second it takes the joint positions and the
edges' residual norms, packs them as one row of floats and hands the row on
without waiting; when the hand-over is full the row is dropped (and
counted), never the simulation.

Rows go to a *sender* that poses the scene (:class:`formation.viz.scene.Poser`)
and sends it to meshcat, paced so that simulated time plays at ``speed``
times real time; when the browser or the server cannot keep up, the sender
skips to the newest row that is due.

With a live server the sender is a separate :mod:`multiprocessing` process
(:mod:`formation.viz.processes`) fed through a :class:`multiprocessing.Queue`
whose ``put_nowait`` never waits (a full queue drops the row): posing and
sending then never compete with the simulation for the interpreter's GIL.
It ends with its parent, however the parent ends. With any other view (a
test double, say) the sender is a thread of this process.

A stop signal does not cut the hand-over in two (:func:`formation.signals.deferred`):
one raised inside ``Queue.put`` can leave the queue unable to send the stop message
that follows. And finishing without waiting (an interrupted run) takes at most
:data:`STOP_LIMIT` s, after which a sender that has not stopped is killed.
"""

from __future__ import annotations

import collections
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from ..signals import deferred
from .processes import exit_with_parent, spawn_context

__all__ = ["DEFAULT_FPS", "STOP_LIMIT", "MeshcatStream", "StreamStats", "frame_count"]

#: Frames per simulated second.
DEFAULT_FPS = 30.0
#: At most this many frames are sent per second of wall time (matters when speed > 1).
DEFAULT_MAX_RATE = 60.0
#: Memory the sender's queue may hold, bytes.
DEFAULT_QUEUE_BYTES = 64 * 2**20
#: Rows the hand-over to the sender process holds while the sender is busy (it moves them to its
#: own queue as they come): past this the observer drops rows instead of waiting.
HANDOVER_ROWS = 256
#: Seconds a stream finished without waiting (or stopped) gives its sender to stop before killing it
#: (a safety net for a sender that does not answer, not a schedule: one that does stops in milliseconds).
STOP_LIMIT = 5.0
_CLOSE, _ABORT = "close", "abort"  # control messages to the sender process: play what is queued, or stop now


@dataclass
class StreamStats:
    """What happened to the frames of one run.

    Attributes:
        queued: frames the observer handed to the sender.
        dropped: frames dropped because the hand-over was full (the sender was behind).
        skipped: frames the sender skipped because a newer one was due.
        discarded: frames left unplayed when the stream was finished without waiting.
        sent: frames sent to meshcat.
        send_time: wall time the sender spent posing and sending, s.
        error: why streaming stopped early (the server stopped answering), or "".
    """

    queued: int = 0
    dropped: int = 0
    skipped: int = 0
    discarded: int = 0
    sent: int = 0
    send_time: float = 0.0
    error: str = ""


def frame_count(duration: float, fps: float = DEFAULT_FPS) -> int:
    """Frames a run of ``duration`` s gives at ``fps`` (t = 0 included)."""
    return int(math.floor(duration * fps + 1e-9)) + 1


class _Pacer:
    """The sender's loop: a queue of rows, shown at ``speed`` times real time, stale rows skipped.

    ``clock`` (s) and :meth:`_sleep` are the only places it meets wall time, so that a test can
    run it on a virtual clock and check the schedule exactly, whatever the machine's load.
    """

    def __init__(
        self,
        show: Callable[[np.ndarray], None],
        *,
        speed: float,
        max_rate: float,
        capacity: int,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.show = show
        self.clock = clock
        self.speed = speed
        self.min_interval = 1.0 / max_rate if max_rate and max_rate > 0 else 0.0
        self.capacity = capacity
        self.queue: collections.deque = collections.deque()
        self.wake = threading.Event()
        self.closing = False
        self.abort = False
        self.anchor: float | None = None
        self.last_sent_t = -math.inf
        self.stats = StreamStats()

    def put(self, row: np.ndarray) -> None:
        if len(self.queue) >= self.capacity or self.stats.error:
            self.stats.dropped += 1
            return
        self.queue.append(row)
        self.stats.queued += 1
        self.wake.set()

    def close(self, *, wait: bool) -> None:
        self.closing = True
        if not wait:
            self.abort = True
        self.wake.set()

    def _sleep(self, seconds: float) -> None:
        """Wait ``seconds`` or until a row or a close arrives."""
        self.wake.wait(seconds)
        self.wake.clear()

    def _due(self, t: float) -> float:
        assert self.anchor is not None
        return self.anchor if not math.isfinite(self.speed) else self.anchor + t / self.speed

    def run(self) -> StreamStats:
        last_send = -math.inf
        while True:
            if not self.queue:
                if self.closing:
                    return self.stats
                self._sleep(0.1)
                continue
            now = self.clock()
            if self.anchor is None:
                t0 = float(self.queue[0][0])
                self.anchor = now - (t0 / self.speed if math.isfinite(self.speed) else 0.0)
            if self.abort:
                while len(self.queue) > 1:
                    self.queue.popleft()
                    self.stats.discarded += 1
            else:
                while len(self.queue) > 1 and self._due(float(self.queue[1][0])) <= now:
                    self.queue.popleft()
                    self.stats.skipped += 1
                wait = max(self._due(float(self.queue[0][0])) - now, last_send + self.min_interval - now)
                if wait > 0:
                    self._sleep(min(wait, 0.1))
                    continue
            row = self.queue.popleft()
            began = self.clock()
            try:
                self.show(row)
            except Exception as error:  # noqa: BLE001 (the viewer must never stop the run)
                self.stats.error = f"{type(error).__name__}: {error}"
                self.queue.clear()
                return self.stats
            last_send = self.clock()
            self.stats.send_time += last_send - began
            self.stats.sent += 1
            self.last_sent_t = float(row[0])
            if self.abort and not self.queue:
                return self.stats


def _split(row: np.ndarray, sizes: list[int], edges: int) -> tuple[list[np.ndarray], np.ndarray]:
    qs, k = [], 1
    for n in sizes:
        qs.append(row[k : k + n])
        k += n
    return qs, row[k : k + edges]


def _capacity(row_size: int, capacity: int | None) -> int:
    if capacity is not None:
        return int(capacity)
    return max(16, min(1_000_000, DEFAULT_QUEUE_BYTES // (8 * row_size + 64)))


class MeshcatStream:
    """Stream a simulation to a :class:`~formation.viz.view.SceneView`.

    Use it as an observer of :func:`formation.simulation.simulate`, then call
    :meth:`finish`. The first frame starts the sender.

    Args:
        view: the live scene, already loaded (``SceneView.load``).
        fps: frames per simulated second (at most).
        speed: simulated seconds per wall second; ``math.inf``: the newest frame as soon as possible.
        max_rate: at most this many frames per wall second.
        capacity: frames the sender may hold; default: what fits in 64 MiB.
        process: send from a separate process (default: when the view draws
            into a live server through a :class:`~formation.viz.window.ZmqWindow`).
    """

    def __init__(
        self,
        view,
        *,
        fps: float = DEFAULT_FPS,
        speed: float = 1.0,
        max_rate: float = DEFAULT_MAX_RATE,
        capacity: int | None = None,
        process: bool | None = None,
    ) -> None:
        if not (fps > 0 and math.isfinite(fps)):
            raise ValueError(f"fps must be a positive number, got {fps!r}")
        if not speed > 0:
            raise ValueError(f"speed must be positive (math.inf: as fast as possible), got {speed!r}")
        self.view = view
        self.fps = float(fps)
        #: being called 4 times per frame is enough: a frame is then at most 1/(4 fps) late
        #: (see formation.simulation.Observer)
        self.observe_every = 0.25 / self.fps
        self.speed = float(speed)
        self.max_rate = float(max_rate)
        self.names = [r.name for r in view.scene.robots]
        from ..configuration_space import ConfigurationSpace  # (Pinocchio: here, not in the sender process)

        # each robot's configuration in formation's coordinates (nq: a root's pose coordinates included)
        self.sizes = [ConfigurationSpace(r.model).nq for r in view.scene.robots]
        self.edges = len(view.scene.edges)
        self.row_size = 1 + sum(self.sizes) + self.edges
        self.capacity = _capacity(self.row_size, capacity)
        window = getattr(getattr(view, "vis", None), "window", None)
        self.process = hasattr(window, "zmq_url") if process is None else bool(process)
        self.stats = StreamStats()
        self._next = -math.inf
        self._first_wall: float | None = None
        self._last_t = -math.inf
        self._started = False
        self._finished = False
        # thread sender
        self._pacer: _Pacer | None = None
        self._thread: threading.Thread | None = None
        # process sender
        self._sender = None
        self._rows = None
        self._reply = None

    # -- the simulation side (never blocks) ---------------------------------------------

    def __call__(self, k: int, t: float, states, torques) -> None:
        if t < self._next or self._finished:
            return
        self._next = (math.floor(t * self.fps + 1e-9) + 1) / self.fps
        with deferred():  # (the module: a stop signal waits until the row is handed over)
            if not self._started:
                self.start()
            qs = {name: states[name].q for name in self.names}
            norms = self.view.norms(qs) if self.edges else []
            row = np.empty(self.row_size)
            row[0] = t
            row[1 : 1 + sum(self.sizes)] = np.concatenate([np.asarray(qs[n], dtype=float) for n in self.names])
            row[1 + sum(self.sizes) :] = norms
            if self._first_wall is None:
                self._first_wall = time.monotonic()
            self._last_t = t
            if self.process:
                self._hand_over(row.tobytes())
            else:
                assert self._pacer is not None
                self._pacer.put(row)

    def _hand_over(self, data: bytes) -> None:
        """Hand a row to the sender process without ever waiting; drop it if the hand-over is full."""
        if self._rows is None or self.stats.error:
            self.stats.dropped += 1
            return
        if not self._sender.is_alive():
            self.stats.error = f"the stream's sender process stopped (exit code {self._sender.exitcode})"
            self.stats.dropped += 1
            return
        try:
            self._rows.put_nowait(data)
            self.stats.queued += 1
        except queue.Full:
            self.stats.dropped += 1

    # -- control ----------------------------------------------------------------------

    def start(self) -> MeshcatStream:
        if self._started:
            return self
        self._started = True
        if self.process:
            self._start_process()
        else:
            view = self.view
            poser = view.poser

            def show(row: np.ndarray) -> None:
                qs, norms = _split(row, self.sizes, self.edges)
                view.show(poser.pose(qs, norms))

            self._pacer = _Pacer(show, speed=self.speed, max_rate=self.max_rate, capacity=self.capacity)
            self._thread = threading.Thread(target=self._pacer.run, name="meshcat-stream", daemon=True)
            self._thread.start()
        return self

    def _start_process(self) -> None:
        window = self.view.vis.window
        window.flush()
        spec = {
            "poser": self.view.poser,
            "zmq_url": window.zmq_url,
            "web_url": window.web_url,
            "timeout": window.timeout_ms / 1000,
            "speed": self.speed,
            "max_rate": self.max_rate,
            "capacity": self.capacity,
            "sizes": self.sizes,
            "edges": self.edges,
        }
        context = spawn_context()
        self._rows = context.Queue(HANDOVER_ROWS)
        self._rows.cancel_join_thread()  # exiting never waits for rows a dead sender cannot take
        self._reply, theirs = context.Pipe(duplex=False)
        self._sender = context.Process(
            target=_send, args=(spec, self._rows, theirs), name="formation-stream", daemon=True
        )
        self._sender.start()
        theirs.close()

    @property
    def sender_pid(self) -> int | None:
        """The sender process's id (``None``: no process, or not started)."""
        return self._sender.pid if self._sender is not None else None

    @property
    def running(self) -> bool:
        if self._sender is not None:
            return self._sender.is_alive()
        return self._thread is not None and self._thread.is_alive()

    def remaining(self) -> float:
        """Wall seconds of playback still queued, estimated (0 when caught up)."""
        if self._first_wall is None or not math.isfinite(self.speed) or self.stats.error:
            return 0.0
        return max(0.0, self._last_t / self.speed - (time.monotonic() - self._first_wall))

    def finish(self, *, wait: bool = True, timeout: float | None = None) -> StreamStats:
        """No more frames: play what is queued (``wait``), or show the newest frame and stop.

        ``wait`` blocks for at most ``timeout`` seconds (``None``: until
        played); a ``KeyboardInterrupt`` while waiting stops the playback and
        is re-raised. Without ``wait`` it returns within :data:`STOP_LIMIT` s
        (``timeout``, if given and shorter), whatever the sender does.
        """
        if self._finished:
            return self.stats
        self._finished = True
        if not self._started:
            return self.stats
        if not wait:
            timeout = STOP_LIMIT if timeout is None else min(timeout, STOP_LIMIT)
        try:
            if self.process:
                self._finish_process(wait, timeout)
            else:
                self._finish_thread(wait, timeout)
        except KeyboardInterrupt:
            self.stop()
            raise
        return self.stats

    def _join(self, alive: Callable[[], bool], join: Callable[[float], None], timeout: float | None) -> bool:
        deadline = None if timeout is None else time.monotonic() + timeout
        while alive():
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                return False
            join(0.2 if left is None else min(0.2, left))
        return True

    def _finish_thread(self, wait: bool, timeout: float | None) -> None:
        assert self._pacer is not None and self._thread is not None
        with deferred():
            self._pacer.close(wait=wait)
        if not self._join(self._thread.is_alive, self._thread.join, timeout):
            with deferred():
                self._pacer.close(wait=False)
            self._thread.join(STOP_LIMIT)
        self._merge(self._pacer.stats)

    def _finish_process(self, wait: bool, timeout: float | None) -> None:
        began = time.monotonic()
        self._control(_CLOSE if wait else _ABORT, STOP_LIMIT if timeout is None else timeout)
        left = None if timeout is None else max(0.0, timeout - (time.monotonic() - began))  # (one budget for both)
        if not self._join(self._sender.is_alive, self._sender.join, left):
            self._kill()
        self._collect()

    def _control(self, message: str, timeout: float) -> None:
        """Tell the sender process to close or abort (waiting for room in the hand-over, at most ``timeout`` s:
        the sender takes rows as they come, so room is a matter of milliseconds unless it is stuck)."""
        if not self._sender.is_alive():
            return
        try:
            with deferred():
                self._rows.put(message, timeout=timeout)
        except (queue.Full, ValueError, OSError):
            self._kill()

    def _collect(self) -> None:
        """The sender's own account of the frames, merged into :attr:`stats`."""
        if self._reply is None:
            return
        child = StreamStats()
        try:
            if self._reply.poll():
                child = StreamStats(**self._reply.recv())
            elif self._sender.exitcode not in (0, None):
                child.error = f"the stream's sender process exited with {self._sender.exitcode}"
        except EOFError:  # (killed: it did not stop in time)
            child.error = f"the stream's sender process exited with {self._sender.exitcode} and said nothing"
        except (OSError, TypeError) as error:
            child.error = f"the stream's sender process said nothing: {error}"
        self._reply.close()
        self._reply = None
        with deferred():
            self._rows.close()
        self._merge(child)

    def _merge(self, child: StreamStats) -> None:
        ours = self.stats
        self.stats = StreamStats(
            queued=ours.queued if self.process else child.queued,
            dropped=ours.dropped + child.dropped,
            skipped=child.skipped,
            discarded=child.discarded,
            sent=child.sent,
            send_time=child.send_time,
            error=child.error or ours.error,  # the sender's own account is the cause; a dead process follows from it
        )

    def _kill(self) -> None:
        if self._sender is not None and self._sender.is_alive():
            self._sender.kill()
            self._sender.join()

    def stop(self) -> None:
        """Stop streaming now."""
        self._finished = True
        if self._pacer is not None:
            with deferred():
                self._pacer.close(wait=False)
            if self._thread is not None:
                self._thread.join(STOP_LIMIT)
        if self._sender is not None and self._reply is not None:
            if self._sender.is_alive():
                self._control(_ABORT, STOP_LIMIT)
                self._sender.join(STOP_LIMIT)
                self._kill()
            self._collect()


# -- the sender process -------------------------------------------------------------------


class _RawVisualizer:
    """Enough of ``meshcat.Visualizer`` for :class:`~formation.viz.view.LiveDrawing` (which packs its own commands)."""

    def __init__(self, window) -> None:
        self.window = window


def _send(spec: dict, rows, reply) -> None:
    """The sender process: poses each row (:class:`~formation.viz.posing.Poser`) and sends it to the server, paced."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C goes to the run, which then finishes the stream
    exit_with_parent()
    from .view import LiveDrawing
    from .window import ZmqWindow

    poser = spec["poser"]
    sizes, edges = spec["sizes"], spec["edges"]
    window = ZmqWindow(spec["zmq_url"], spec["web_url"], timeout=spec["timeout"])
    drawing = LiveDrawing(poser, _RawVisualizer(window))

    def show(row: np.ndarray) -> None:
        qs, norms = _split(row, sizes, edges)
        drawing.show(poser.pose(qs, norms))

    pacer = _Pacer(show, speed=spec["speed"], max_rate=spec["max_rate"], capacity=spec["capacity"])

    def read() -> None:
        while True:
            message = rows.get()
            if message in (_CLOSE, _ABORT):
                pacer.close(wait=message == _CLOSE)
                return
            pacer.put(np.frombuffer(message, dtype=float))

    # Read on until the parent's close or abort, even after an error: the rows it hands over are
    # taken (and counted as dropped) rather than left in the hand-over.
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    stats = pacer.run()
    window.close()
    reader.join()
    reply.send(asdict(stats))
