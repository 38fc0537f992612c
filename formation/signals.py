"""Stop signals: SIGINT, SIGTERM and SIGHUP stop a run alike, and none of them cuts a file short.

Ctrl-C sends SIGINT; ``kill``, ``timeout``, SLURM and ``docker stop`` send SIGTERM; a closed
terminal sends SIGHUP. Two pieces:

* :func:`stop_on_signals` (the commands' ``main``): within it a stop signal raises
  :class:`Interrupted`, a ``KeyboardInterrupt``, where the main thread is, so that the simulation
  loops stop as on Ctrl-C and keep what they computed.
* :class:`SignalHold` and :func:`held` (writing an output folder): a stop signal that arrives
  while held is kept and delivered when the hold is released, once the files are written;
  unless one came already (the run is stopping for it: the one held asked for the same).
  SIGKILL still stops the process at once.
* :func:`deferred` (a few lines that must not be cut in two): a stop signal that arrives within
  is raised when the block ends. Python raises a handler's exception between any two bytecodes,
  inside ``threading`` and ``multiprocessing`` code too, whose locks and conditions it can leave
  inconsistent (an interrupted ``Condition.notify`` loses the next wake-up: a
  ``multiprocessing.Queue`` then never sends the next item put); the live stream hands its rows
  over and its stop message within one.

Python runs signal handlers in the main thread only, so both are no-ops in any other thread (a
Dask worker's run, say), where no signal can interrupt anything anyway. A signal the process
ignores (``nohup`` ignores SIGHUP) stays ignored, except SIGINT, which a shell ignores in
background jobs and which must still stop a run started that way.

>>> import signal
>>> Interrupted(signal.SIGTERM).exit_code
143
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Iterator

__all__ = [
    "STOP_SIGNALS", "Interrupted", "SignalHold", "deferred", "held", "received_signal", "stop_on_signals", "stop_reason",
]

#: The signals that stop a run and keep its results.
STOP_SIGNALS: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class Interrupted(KeyboardInterrupt):
    """A stop signal arrived (raised by :func:`stop_on_signals`' handler).

    Attributes:
        signum: the signal's number.
        name: its name (``"SIGTERM"``).
        exit_code: what a shell reports for a process that signal stopped: ``128 + signum``
            (130 for SIGINT, 143 for SIGTERM, 129 for SIGHUP).
    """

    def __init__(self, signum: int) -> None:
        self.signum = int(signum)
        self.name = signal.Signals(signum).name
        self.exit_code = 128 + self.signum
        super().__init__(self.name)


class _State:
    """What the handler knows: whether :func:`stop_on_signals` is active, the holds, what came."""

    stopping = 0  # depth of stop_on_signals blocks
    received: int | None = None  # the first stop signal seen while stopping
    holding = 0  # holds started and not yet released
    deferring = 0  # depth of deferred() blocks (the main thread's)
    pending: list[int] = []  # signals that came while held or deferred, in order
    replaced: dict[int, object] = {}  # the handlers a hold replaced, put back on release


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def _on_signal(signum: int, frame) -> None:
    if _State.holding or _State.deferring:
        _State.pending.append(signum)
        return
    _deliver(signum, frame)


def _deliver(signum: int, frame, held: bool = False) -> None:
    if _State.stopping:
        if held and _State.received is not None:
            return  # the run is stopping for an earlier one: its results were being written
        if _State.received is None:
            _State.received = signum
        raise Interrupted(signum)
    handler = signal.getsignal(signum)  # (a hold put the previous handler back before delivering)
    if callable(handler) and handler is not _on_signal:
        handler(signum, frame)


@contextlib.contextmanager
def stop_on_signals() -> Iterator[None]:
    """Within: SIGINT, SIGTERM and SIGHUP raise :class:`Interrupted` (outside a hold; see the module).

    The previous handlers are back when the block ends.
    """
    if not _main_thread():
        yield
        return
    saved = {signum: signal.getsignal(signum) for signum in STOP_SIGNALS}
    _State.stopping += 1
    _State.received = None
    try:
        for signum, previous in saved.items():
            if previous is signal.SIG_IGN and signum != signal.SIGINT:
                continue
            signal.signal(signum, _on_signal)
        yield
    finally:
        _State.stopping -= 1
        for signum, previous in saved.items():
            signal.signal(signum, previous if previous is not None else signal.SIG_DFL)


class _Deferral:
    """:func:`deferred`'s block: counts its depth; at the end of the outermost one, outside any hold,
    the first signal that came within is delivered. (It runs for every row a live stream hands over:
    the main thread is known by its id, one C call, rather than asked of ``threading``.)"""

    main_ident = threading.main_thread().ident

    def __enter__(self) -> None:
        if threading.get_ident() == self.main_ident:
            _State.deferring += 1

    def __exit__(self, *exc) -> None:
        if threading.get_ident() != self.main_ident:
            return
        _State.deferring -= 1
        if _State.deferring or _State.holding or not _State.pending:
            return
        pending, _State.pending = _State.pending, []
        _deliver(pending[0], None)


_DEFERRAL = _Deferral()
if hasattr(os, "register_at_fork"):  # a forked child's main thread is the thread that forked (as threading has it)
    os.register_at_fork(after_in_child=lambda: setattr(_Deferral, "main_ident", threading.get_ident()))


def deferred() -> _Deferral:
    """A block that a stop signal does not cut: one that comes within is raised when it ends.

    For code that Python's ``threading`` or ``multiprocessing`` primitives run in the main thread
    during a run (see the module). Cheap (two counter updates), reentrant, and a no-op in any other
    thread; it defers only the signals :func:`stop_on_signals` or a hold handle.

    >>> with deferred():
    ...     pass
    """
    return _DEFERRAL


def received_signal() -> int | None:
    """The first stop signal that came within the current (or last) :func:`stop_on_signals` block, if any
    (what the command's exit code says)."""
    return _State.received


def stop_reason(default: str) -> str:
    """Why a run that :func:`stop_on_signals` interrupted stopped: ``default`` (the loops' SIGINT wording)
    unless another signal stopped it."""
    signum = _State.received
    if signum is None or signum == signal.SIGINT:
        return default
    return f"stopped by {signal.Signals(signum).name}"


class SignalHold:
    """Holds stop signals from :meth:`start` to :meth:`release`, then delivers the first one that came.

    Holds nest (the signals are delivered when the last one is released); a hold is started and
    released at most once each, and releasing one never started does nothing. Only signals handled
    in Python are held (SIGINT by default; all three within :func:`stop_on_signals`): one left to the
    operating system's default keeps it.
    """

    def __init__(self) -> None:
        self.started = False
        self.released = False

    def start(self) -> None:
        if self.started or not _main_thread():
            return
        self.started = True
        if _State.holding == 0:
            for signum in STOP_SIGNALS:
                handler = signal.getsignal(signum)
                if callable(handler) and handler is not _on_signal:
                    _State.replaced[signum] = handler
                    signal.signal(signum, _on_signal)
        _State.holding += 1

    def release(self, deliver: bool = True) -> None:
        """End the hold; the first signal that came meanwhile is delivered (``deliver=False``: dropped,
        when an error is already stopping the run)."""
        if not self.started or self.released:
            return
        self.released = True
        _State.holding -= 1
        if _State.holding:
            return
        for signum, handler in _State.replaced.items():
            signal.signal(signum, handler)
        _State.replaced.clear()
        pending, _State.pending = _State.pending, []
        if pending and deliver:
            _deliver(pending[0], None, held=True)


@contextlib.contextmanager
def held() -> Iterator[SignalHold]:
    """A :class:`SignalHold` for the block: a stop signal during it is delivered when it ends
    (dropped if the block raises: its error is what stops the run then)."""
    hold = SignalHold()
    hold.start()
    try:
        yield hold
    except BaseException:
        hold.release(deliver=False)
        raise
    hold.release()
