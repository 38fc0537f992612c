"""A run's output folder, claimed by the run before it simulates and written one whole file at a time.

:meth:`OutputFolder.claim` makes the folder (or takes an existing empty one) and puts a claim in
it, ``.formation-run``, created exclusively (``O_EXCL``) and locked (``fcntl.flock``) for as long
as the run writes: of two runs into one folder, exactly one gets it, and the other is refused at
once, before it simulates. Creating the claim is also the test that the folder can be written.
Each file then goes in whole (:func:`formation.atomic.atomic_path`); the run writes
``summary.json`` last, listing the folder's files and the run's status, and :meth:`finish` takes
the claim away. A folder that still holds ``.formation-run`` was left by a run that was killed
(SIGKILL, a power cut) while writing it: its ``summary.json``, if any, is not to be trusted.

>>> import tempfile, pathlib
>>> folder = OutputFolder.claim(pathlib.Path(tempfile.mkdtemp()) / "run")
>>> _ = folder.write_text("summary.json", "{}")
>>> folder.finish()
>>> sorted(p.name for p in folder.path.iterdir())
['summary.json']
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Iterator
from pathlib import Path

from .atomic import atomic_path, write_bytes_atomically
from .errors import FormationError

__all__ = ["CLAIM", "OutputDirectoryError", "OutputFolder"]

#: The claim a run keeps in its output folder while it writes it.
CLAIM = ".formation-run"


class OutputDirectoryError(FormationError):
    """The output directory exists and is not empty, is another run's, or cannot be created or written."""


class OutputFolder:
    """An output folder claimed by this process (see the module).

    Attributes:
        path: the folder.
        created: whether :meth:`claim` made it (then :meth:`abandon` removes it if it is left empty).
        finished: :meth:`finish` was called: the folder is complete and no longer claimed.
    """

    def __init__(self, path: Path, created: bool, claim_fd: int) -> None:
        self.path = path
        self.created = created
        self.finished = False
        self._claim_fd: int | None = claim_fd

    @classmethod
    def claim(cls, path: str | Path, *, new: bool = False) -> OutputFolder:
        """Claim ``path``: made if it does not exist (with its parents), else it must be an empty folder.

        Args:
            new: refuse an existing folder, even an empty one (a default, time-stamped folder:
                its caller tries the next name).

        Raises:
            OutputDirectoryError: ``path`` is a file, a folder that is not empty or that another run
                claimed, or it cannot be created or written.
        """
        path = Path(path)
        _refuse_taken(path, new)
        created = False
        try:
            if not path.is_dir():
                path.parent.mkdir(parents=True, exist_ok=True)
                try:
                    path.mkdir()
                    created = True
                except FileExistsError:  # another run made it just now
                    if new:
                        raise OutputDirectoryError(f"output directory {path} exists") from None
        except OSError as error:
            raise OutputDirectoryError(f"cannot create the output directory {path}: {_reason(error)}") from None
        claim = path / CLAIM
        try:
            fd = os.open(claim, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            raise OutputDirectoryError(
                f"output directory {path} is being written by another run; nothing is overwritten: choose another --out"
            ) from None
        except OSError as error:
            _remove_if_empty(path, created)
            raise OutputDirectoryError(f"cannot write into the output directory {path}: {_reason(error)}") from None
        folder = cls(path, created, fd)
        try:
            # held until the claim is released (_owner tells a live run by it); waited for, not refused: the claim
            # file is ours (O_EXCL), and the only other lock is another run's look at it (_owner's shared lock, released
            # at once), which made both runs fail when it fell between the file's creation and this lock
            fcntl.flock(fd, fcntl.LOCK_EX)
            os.write(fd, f"{os.getpid()}\n".encode())
            others = [entry for entry in os.listdir(path) if entry != CLAIM]
        except OSError as error:
            folder.abandon()
            raise OutputDirectoryError(f"cannot write into the output directory {path}: {_reason(error)}") from None
        if others:  # something came in between the first look and the claim
            folder.abandon()
            raise OutputDirectoryError(_not_empty(path))
        return folder

    @contextlib.contextmanager
    def file(self, name: str) -> Iterator[Path]:
        """A temporary path for the file ``name``: renamed into place when the block ends (see the module)."""
        with atomic_path(self.path / name) as partial:
            yield partial

    def write_bytes(self, name: str, data: bytes) -> Path:
        """``name`` in the folder, holding ``data``, written whole."""
        return write_bytes_atomically(self.path / name, data)

    def write_text(self, name: str, text: str) -> Path:
        """``name`` in the folder, holding ``text`` (UTF-8), written whole."""
        return self.write_bytes(name, text.encode("utf-8"))

    def finish(self) -> None:
        """The folder is complete (``summary.json`` written): take the claim away."""
        self._release()

    def abandon(self) -> None:
        """Nothing (more) will be written: remove the claim, and the folder if this run made it and it is empty.

        What the run had already written stays (an interrupted run's files are kept); does nothing
        once :meth:`finish` was called.
        """
        if self._release():
            _remove_if_empty(self.path, self.created)

    def _release(self) -> bool:
        """Remove the claim and close it (the lock goes with it); False if that was done already."""
        if self.finished:
            return False
        self.finished = True
        with contextlib.suppress(OSError):
            (self.path / CLAIM).unlink()
        if self._claim_fd is not None:
            with contextlib.suppress(OSError):
                os.close(self._claim_fd)
            self._claim_fd = None
        return True

    def __repr__(self) -> str:
        return f"OutputFolder({str(self.path)!r}{', finished' if self.finished else ''})"


def _refuse_taken(path: Path, new: bool) -> None:
    """Refuse, before touching anything, a path that is a file, another run's folder, or a non-empty one."""
    if not path.exists():
        return
    if not path.is_dir():
        raise OutputDirectoryError(f"output path {path} exists and is not a directory")
    if new:
        raise OutputDirectoryError(f"output directory {path} exists")
    try:
        entries = os.listdir(path)
    except OSError as error:
        raise OutputDirectoryError(f"cannot read the output directory {path}: {_reason(error)}") from None
    if CLAIM in entries:
        raise OutputDirectoryError(
            f"output directory {path} is being written by another run{_owner(path / CLAIM)}; "
            "nothing is overwritten: choose another --out"
        )
    if entries:
        raise OutputDirectoryError(_not_empty(path))


def _owner(claim: Path) -> str:
    """`` (pid N)`` while the run that claimed it holds its lock; what it means when none does."""
    try:
        fd = os.open(claim, os.O_RDONLY)
    except OSError:
        return ""
    try:
        pid = os.read(fd, 32).decode(errors="replace").strip()
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except OSError:
            return f" (pid {pid})" if pid.isdigit() else ""
        return f", or was left by a run killed while writing it ({CLAIM} is still there)"
    finally:
        os.close(fd)


def _not_empty(path: Path) -> str:
    return f"output directory {path} exists and is not empty; nothing is overwritten: choose another --out or remove it"


def _reason(error: OSError) -> str:
    return error.strerror or str(error)


def _remove_if_empty(path: Path, created: bool) -> None:
    if created:
        with contextlib.suppress(OSError):
            path.rmdir()  # only an empty folder goes
