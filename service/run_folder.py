"""Taking a run folder for one run: created, locked against a second run, emptied on demand.

A run holds ``run.lock`` in its folder for as long as it runs: the file holds the run's pid
and is locked with :func:`fcntl.flock` on an open descriptor, so the kernel drops the lock
when the process ends, however it ends (a run killed with SIGKILL never leaves its folder
locked; the stale ``run.lock`` it leaves is taken over by the next run). A folder that
already holds a run's outputs is refused unless the caller forces it, and then those
outputs are removed first, so the new run's folder never mixes two runs.
"""

from __future__ import annotations

import errno
import fcntl
import os
from pathlib import Path
from types import TracebackType
from typing import Final, Self

LOCK_FILE: Final = "run.lock"
RUN_OUTPUTS: Final = ("metrics.json", "run.png", "telemetry.mcap", "error.log")
"""The files a run writes into its folder (``error.log`` only when it failed)."""


class RunFolderError(Exception):
    """A run folder that cannot be used; the message is one line that names the folder."""


class RunFolder:
    """The folder of one run, held (locked) from :meth:`acquire` to :meth:`release`.

    As a context manager it acquires the folder (unless already held) and releases it.

    Args:
        path: The run folder; created with its parents if missing.
        force: Replace the outputs of an earlier run in the folder instead of refusing.

    Example:
        >>> with RunFolder(Path("runs/today"), force=True) as folder:  # doctest: +SKIP
        ...     run_team(team, folder.path)
    """

    def __init__(self, path: Path, *, force: bool = False) -> None:
        self.path = path
        self._force = force
        self._fd: int | None = None

    def acquire(self) -> None:
        """Create and lock the folder; remove an earlier run's outputs when forced.

        Raises:
            RunFolderError: the path is a file or cannot be created or written (permission,
                read-only file system, …); another run holds the folder; the folder holds
                an earlier run's outputs and ``force`` is off.
        """
        path = self.path
        try:
            if path.exists() and not path.is_dir():
                raise RunFolderError(f"--out {path}: exists and is not a folder")
            path.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise RunFolderError(f"--out {path}: cannot create the folder: {_why(err)}") from None
        self._fd = self._lock(path / LOCK_FILE)
        try:
            self._clear_earlier_run()
            os.ftruncate(self._fd, 0)
            os.write(self._fd, f"{os.getpid()}\n".encode())
        except BaseException:
            self.release()
            raise

    def _lock(self, lock_path: Path) -> int:
        while True:
            try:
                fd = os.open(lock_path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            except OSError as err:
                raise RunFolderError(
                    f"--out {self.path}: cannot write in it: {_why(err)}"
                ) from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _read_pid(fd)
                os.close(fd)
                who = f" (pid {holder})" if holder else ""
                raise RunFolderError(
                    f"--out {self.path}: in use by another run{who}; wait for it to end or "
                    "choose another folder"
                ) from None
            except OSError as err:
                os.close(fd)
                raise RunFolderError(f"--out {self.path}: cannot lock it: {_why(err)}") from None
            # The holder before us may have removed the file after we opened it: a lock on a
            # removed file guards nothing, so start again on the file now at that path.
            try:
                same = os.stat(lock_path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                return fd
            os.close(fd)

    def _clear_earlier_run(self) -> None:
        earlier = [name for name in RUN_OUTPUTS if (self.path / name).exists()]
        if not earlier:
            return
        if not self._force:
            raise RunFolderError(
                f"--out {self.path}: already holds a run ({', '.join(earlier)}); add --force "
                "to replace it, or choose another folder"
            )
        for name in earlier:
            try:
                (self.path / name).unlink()
            except OSError as err:
                raise RunFolderError(
                    f"--out {self.path}: cannot remove the earlier {name}: {_why(err)}"
                ) from None

    def release(self) -> None:
        """Remove the lock file and drop the lock; safe to call twice."""
        fd, self._fd = self._fd, None
        if fd is None:
            return
        try:
            # Removed while still locked, so a run waiting on this file sees it is stale.
            (self.path / LOCK_FILE).unlink(missing_ok=True)
        except OSError:
            pass  # a lock file left behind is harmless: the next run takes it over
        finally:
            os.close(fd)

    def __enter__(self) -> Self:
        if self._fd is None:
            self.acquire()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.release()


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode(errors="replace").strip()
        return int(text) if text.isdigit() else None
    except OSError:
        return None


def _why(err: OSError) -> str:
    """An OS error in a few words, without the path (the message names it already)."""
    if err.errno in (errno.EACCES, errno.EPERM):
        return "permission denied"
    if err.errno == errno.EROFS:
        return "read-only file system"
    return err.strerror or type(err).__name__
