"""The viewer's helper processes (the figures, the replay, the stream's sender): how they start and how they end.

They are :mod:`multiprocessing` processes. The stream's sender, started
mid-run, is always a ``spawn`` one: a fresh interpreter, never a fork of a
process that may hold threads (a library user's, a test runner's, the
compiled loop's). The figure and replay processes (:class:`Helper`) start
before the run does, and :func:`helper_context` forks them when that is safe:
on Linux, from a process that has one thread (``formation-run`` starts them
before it imports NumPy, whose BLAS starts a thread); the child then skips a
new interpreter's start and the parent's imports. Anywhere else they are
``spawn`` processes too.

All are daemons, so a parent that exits normally ends them, and each watches
its parent (:func:`exit_with_parent`), so a parent killed outright, which
runs no exit handler, ends them too: a run that dies leaves nothing running.
A helper ignores the stop signals (:data:`formation.signals.STOP_SIGNALS`):
the run decides, and an interrupted run still has its partial result drawn.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import threading
import traceback

__all__ = [
    "WAIT_LIMIT",
    "CallerDone",
    "Helper",
    "HelperError",
    "exit_with_parent",
    "helper_context",
    "helper_setup",
    "next_message",
    "spawn_context",
    "wanted",
]

#: Seconds :meth:`Helper.receive` waits for an answer at most (a safety net, not a schedule).
WAIT_LIMIT = 600.0
#: Blocked while a helper is forked, so that none reaches the child before it ignores them.
_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def spawn_context():
    """The :mod:`multiprocessing` context of a fresh interpreter (``spawn``)."""
    return multiprocessing.get_context("spawn")


def _threads() -> int:
    """This process's threads as the kernel counts them (a library's native threads too); 0 if unknown."""
    try:
        return len(os.listdir("/proc/self/task"))
    except OSError:
        return 0


def helper_context():
    """``fork`` on Linux from a process with one thread (nothing can hold a lock the child would wait on), else ``spawn``."""
    if sys.platform.startswith("linux") and _threads() == 1:
        return multiprocessing.get_context("fork")
    return spawn_context()


def wanted(variable: str, environ=None) -> bool:
    """Whether to use a helper process: unless the environment variable ``variable`` is ``0`` (or ``false``, ``no``, ``off``)."""
    value = (os.environ if environ is None else environ).get(variable, "").strip().lower()
    return value not in ("0", "false", "no", "off")


def exit_with_parent() -> None:
    """In a child process: end it the moment its parent is gone (a thread waits on the parent's sentinel)."""
    parent = multiprocessing.parent_process()
    if parent is None:
        return

    def watch() -> None:
        parent.join()  # returns when the parent's sentinel closes: the parent ended, however
        os._exit(0)

    threading.Thread(target=watch, name="formation-parent-watch", daemon=True).start()


def helper_setup() -> None:
    """In a helper process, first: ignore the stop signals (the run decides), end with the parent."""
    for signum in _STOP_SIGNALS:
        signal.signal(signum, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOP_SIGNALS)  # blocked by the parent while it forked
    exit_with_parent()


class HelperError(RuntimeError):
    """A helper process could not do its job (the message says why).

    ``reported``: the job itself failed there, with the error ``message`` (which any
    process would meet again); otherwise the process failed (it could not start,
    died or hung), and the caller may do the job itself.
    """

    def __init__(self, text: str, *, reported: bool = False, message: str = "") -> None:
        super().__init__(text)
        self.reported = reported
        self.message = message or text


def error_reply(error: BaseException) -> dict:
    """What a helper sends back for a job that failed: the exception's one line, and its message."""
    return {"error": "".join(traceback.format_exception_only(type(error), error)).strip(), "message": str(error)}


class CallerDone(Exception):
    """In a helper process: the caller closed the pipe before sending the next message (it needs no more)."""


def next_message(connection):
    """In a helper process: the caller's next message.

    Raises:
        CallerDone: the caller closed the pipe first.
    """
    try:
        return connection.recv()
    except EOFError:
        raise CallerDone from None


class Helper:
    """One helper process, talked to over a :func:`multiprocessing.Pipe`: messages sent by a thread, answers received.

    Subclasses name the process (``what``, in messages) and raise their own
    :class:`HelperError` subclass (``error``). The process runs
    ``target(connection)``, which calls :func:`helper_setup` first.
    """

    what = "the helper process"
    error: type[HelperError] = HelperError
    #: the environment variable that turns it off (``0``: the job is done in the caller's process)
    variable = ""
    #: the module whose import it saves the caller (a caller that has it already does the job itself)
    module = ""
    #: the process's name
    process_name = "formation-helper"

    def __init__(self, process, connection) -> None:
        self._process = process
        self._connection = connection
        self._senders: list[threading.Thread] = []
        self._send_error = ""

    #: the module whose ``warm_up()`` imports what the job needs, called first in the process (while the
    #: caller prepares the job)
    warm_up_module = ""

    @staticmethod
    def answer(connection) -> dict:
        """In the process: receive the job (:func:`next_message`), do it, return the reply (a subclass's)."""
        raise NotImplementedError

    @classmethod
    def serve(cls, connection) -> None:
        """The process's body: :func:`helper_setup`, the warm-up, then :meth:`answer`'s reply (or the
        error it raised, :func:`error_reply`) sent back; nothing when the caller needs nothing after all."""
        helper_setup()
        if cls.warm_up_module:
            import importlib

            importlib.import_module(cls.warm_up_module).warm_up()
        try:
            reply = cls.answer(connection)
        except CallerDone:
            return
        except Exception as error:  # noqa: BLE001 - reported to the caller, which may do the job itself
            reply = error_reply(error)
        try:
            connection.send(reply)
        except OSError:  # the caller is gone
            pass

    @classmethod
    def start(cls):
        """Start the process (:func:`helper_context`); an instance of ``cls``.

        Raises:
            HelperError (``cls.error``): it cannot be started.
        """
        context = helper_context()
        ours, theirs = context.Pipe()
        process = context.Process(target=cls.serve, args=(theirs,), name=cls.process_name, daemon=True)
        forked = context.get_start_method() == "fork" and hasattr(signal, "pthread_sigmask")
        blocked = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS) if forked else None
        try:
            process.start()
        except (AssertionError, OSError, RuntimeError) as error:  # AssertionError: a daemon may not have children
            ours.close()
            raise cls.error(f"cannot start {cls.what}: {error}") from None
        finally:
            theirs.close()
            if blocked is not None:
                signal.pthread_sigmask(signal.SIG_SETMASK, blocked)  # one that came meanwhile is delivered now
        return cls(process, ours)

    @classmethod
    def start_if_wanted(cls):
        """A started helper, or ``None`` for the caller to do the job in its own process.

        In the caller's process when it has imported :attr:`module` already
        (a notebook, a study's worker after its first run: the next job costs
        no import), when it is a daemon (a pool's or a cluster's worker, such
        as a study's: it may not start children, and its siblings have the
        other cores), when :attr:`variable` is ``0`` (:func:`wanted`), or when
        no process can be started.
        """
        if cls.module in sys.modules or multiprocessing.current_process().daemon or not wanted(cls.variable):
            return None
        try:
            return cls.start()
        except cls.error:
            return None

    def send(self, message) -> None:
        """Hand over ``message`` and return at once (a pipe holds 64 kB; the process reads when it is ready)."""

        def send() -> None:
            try:
                self._connection.send(message)
            except (OSError, ValueError) as error:  # a broken pipe: it died (receive() says so)
                self._send_error = str(error)

        previous = self._senders[-1] if self._senders else None

        def in_order() -> None:
            if previous is not None:
                previous.join()
            send()

        thread = threading.Thread(target=in_order, name=self._process.name, daemon=True)
        self._senders.append(thread)
        thread.start()

    @property
    def sent(self) -> int:
        """How many messages were handed over."""
        return len(self._senders)

    def receive(self, timeout: float = WAIT_LIMIT) -> dict:
        """The process's next answer (a dict).

        Raises:
            HelperError (``error``): it reported an error, exited without an answer or took over ``timeout`` s.
        """
        for thread in self._senders:
            thread.join(timeout)
        try:
            if not self._connection.poll(timeout):
                self.close()
                raise self.error(f"{self.what} took over {timeout:.0f} s")
            reply = self._connection.recv()
        except (EOFError, OSError) as error:
            self._process.join(5)
            detail = f" (sending its job: {self._send_error})" if self._send_error else ""
            raise self.error(
                f"{self.what} exited with code {self._process.exitcode} and no answer{detail}"
                + (f": {error}" if str(error) else "")
            ) from None
        if "error" in reply:
            raise self.error(f"{self.what} failed: {reply['error']}", reported=True, message=reply.get("message", ""))
        return reply

    @property
    def pid(self) -> int | None:
        return self._process.pid

    def close(self) -> None:
        """Stop the process if it still runs (a run that ended without needing it, or failed); idempotent."""
        try:
            self._connection.close()
        except OSError:
            pass
        if self._process.is_alive():
            self._process.kill()
        self._process.join(10)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
