"""``formation-run`` as a person at a terminal meets it, and as a pipe (CI, a script) does.

On a pseudo-terminal (stdin, stdout and stderr all the pty's, which is also the
run's controlling terminal, so that Ctrl-C is the terminal's own SIGINT) the
README's first command must stay up: it waits for its page, streams, then keeps
the finished run playing until Ctrl-C, and exits 0 on it. On a pipe it must
never wait. Every step waits for a line the run prints or for the process to
end (events), never for a guessed time; the timeouts only bound a step that
never happens.
"""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import sys
import termios
import threading
from pathlib import Path

import pytest

from output import CollectedOutput
from sockets import port_is_listening
from test_browser import RECORD_JS, ROBOTS, chromium, launch, url_port, wait_for_robots  # noqa: F401 (fixture)

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.yaml"
#: No display and no BROWSER: nothing may open a browser on the machine running the tests.
HEADLESS_ENV = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "BROWSER")}
HEADLESS_ENV["PYTHONUNBUFFERED"] = "1"


class Terminal:
    """A command on a new pseudo-terminal that is its controlling terminal; its output collected."""

    def __init__(self, args: list[str], cwd: Path) -> None:
        master, slave = os.openpty()
        self.master = master
        self.proc = subprocess.Popen(
            args,
            stdin=slave,
            stdout=slave,
            stderr=slave,
            cwd=cwd,
            env=HEADLESS_ENV,
            start_new_session=True,
            preexec_fn=lambda: fcntl.ioctl(0, termios.TIOCSCTTY, 0),
        )
        os.close(slave)
        self.collected = CollectedOutput()
        threading.Thread(target=self._read, daemon=True).start()

    @property
    def output(self) -> str:
        return self.collected.text

    def _read(self) -> None:
        while True:
            try:
                data = os.read(self.master, 4096)
            except OSError:  # EIO: the last holder of the slave side is gone
                data = b""
            if not data:
                self.collected.close()
                return
            self.collected.add(data.decode("utf-8", "replace"))

    def wait_for(self, text: str, timeout: float = 120.0) -> str:
        """The first output line holding ``text``, as soon as it is printed."""
        line = self.collected.first_line(lambda candidate: text in candidate, timeout)
        if line is None:
            raise AssertionError(f"no line with {text!r} in the terminal: {self.output!r}")
        return line

    def drain(self, timeout: float = 60.0) -> None:
        """Wait until everything the command printed has been read."""
        self.collected.wait_closed(timeout)

    def ctrl_c(self) -> None:
        os.write(self.master, b"\x03")  # the terminal sends SIGINT to its foreground process group

    def close(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
        os.close(self.master)


def test_on_a_terminal_the_run_waits_for_its_page_and_stays_up_until_ctrl_c(chromium, artifacts, tmp_path):  # noqa: F811 (chromium)
    out = tmp_path / "out"
    # The README's first command, on a shorter run. Only the wait's bound is set (`inf`): the default
    # 10 s could run out before a loaded machine's Chromium connects, and the run would then (rightly)
    # start without it. The default bound is tested on its own below.
    term = Terminal(
        [sys.executable, "-m", "formation.cli", str(PAPER), "--duration", "3", "--out", str(out), "--wait-for-browser", "inf"],
        tmp_path,
    )
    context = launch(chromium, tmp_path / "profile")
    try:
        url = term.wait_for("viewer: http").split(" ", 1)[1]
        assert url.startswith("http://127.0.0.1:")
        term.wait_for("no graphical browser here")  # no DISPLAY: it says so instead of opening a text browser
        term.wait_for("waiting until a page connects")
        assert "-> " not in term.output, "the run must not start before the page is there"
        page = context.new_page()
        page.add_init_script(RECORD_JS)
        page.goto(url)
        term.wait_for("viewer: page connected; streaming at real time")
        term.wait_for("status     completed")
        term.wait_for("replays the finished run")
        term.wait_for("Ctrl-C to stop")
        assert term.proc.poll() is None, "on a terminal the finished run stays up"
        first = wait_for_robots(page)
        assert sorted(first["robots"]) == ROBOTS
        page.wait_for_function("() => viewer.animator.actions.length > 0 && viewer.animator.playing", timeout=60000)
        history = page.evaluate("() => window.__formation_history")
        assert history and history[0]["actions"] == 0, "the page saw the stream from its first frame"
        page.screenshot(path=str(artifacts / "terminal_run_page.png"))
        (artifacts / "terminal_run_transcript.txt").write_text(term.output)
        assert port_is_listening(url_port(url))

        term.ctrl_c()
        assert term.proc.wait(60) == 0, term.output
        assert "Traceback" not in term.output, term.output
        assert not port_is_listening(url_port(url))
        assert (out / "summary.json").is_file() and (out / "replay.html").is_file()
    finally:
        term.close()
        context.close()


def test_on_a_terminal_with_no_page_the_run_waits_its_default_bound_then_runs(tmp_path):
    term = Terminal(
        [sys.executable, "-m", "formation.cli", str(PAPER), "--duration", "0.5", "--out", str(tmp_path / "out"), "--no-keep-open"],
        tmp_path,
    )
    try:
        term.wait_for("waiting up to 10 s for the page")
        term.wait_for("viewer: no page connected; running anyway", timeout=300)
        assert term.proc.wait(300) == 0, term.output
        term.drain()
        assert "status     completed" in term.output and "replays the finished run" not in term.output, term.output
    finally:
        term.close()


def test_ctrl_c_while_waiting_for_the_page_exits_130_leaving_nothing(tmp_path):
    out = tmp_path / "out"
    term = Terminal([sys.executable, "-m", "formation.cli", str(PAPER), "--out", str(out), "--wait-for-browser", "inf"], tmp_path)
    try:
        url = term.wait_for("viewer: http").split(" ", 1)[1]
        term.wait_for("waiting until a page connects")
        term.ctrl_c()
        assert term.proc.wait(60) == 130, term.output
        term.drain()
        assert "interrupted while waiting for the page; nothing was simulated or written" in term.output, term.output
        assert "Traceback" not in term.output
        assert not out.exists()  # no empty output folder left behind
        assert not port_is_listening(url_port(url))  # the server went with the run
    finally:
        term.close()


def test_on_a_pipe_the_run_never_waits(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "formation.cli", str(PAPER), "--duration", "1", "--out", str(out), "--no-figures"],
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=HEADLESS_ENV,
        timeout=300,  # bounds a hang only: the run ends by itself
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("viewer: http://127.0.0.1:"), proc.stdout
    assert "waiting" not in proc.stderr and "replays the finished run" not in proc.stdout, (proc.stdout, proc.stderr)
    assert "no graphical browser" not in proc.stderr  # nothing tried to open one
    assert (out / "summary.json").is_file()


def test_quiet_on_a_terminal_never_waits(tmp_path):
    term = Terminal(
        [sys.executable, "-m", "formation.cli", str(PAPER), "--duration", "0.5", "--out", str(tmp_path / "out"), "--quiet"],
        tmp_path,
    )
    try:
        assert term.proc.wait(300) == 0, term.output
        term.drain()
        assert "viewer" not in term.output and "waiting" not in term.output, term.output
    finally:
        term.close()


@pytest.mark.parametrize(
    ("environ", "platform", "expected"),
    [
        ({}, "linux", False),  # a server, CI, ssh without X forwarding
        ({"DISPLAY": ":0"}, "linux", True),
        ({"WAYLAND_DISPLAY": "wayland-0"}, "linux", True),
        ({"BROWSER": "firefox"}, "linux", True),  # the user's explicit choice
        ({}, "darwin", True),
        ({}, "win32", True),
    ],
)
def test_a_browser_is_opened_only_where_a_graphical_one_can_run(environ, platform, expected):
    from formation.viz.browser import can_open_browser

    assert can_open_browser(environ, platform) is expected


@pytest.mark.parametrize("value", ["-1", "soon", "nan"])
def test_bad_wait_for_browser_is_a_usage_error(value, capsys):
    from formation.cli import main

    assert main([str(PAPER), "--wait-for-browser", value]) == 2
    assert "--wait-for-browser" in capsys.readouterr().err
