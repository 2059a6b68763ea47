"""A run's output folder appears whole or not at all, and has one writer at a time.

:class:`RunDir` stages a run in a fresh hidden sibling ``.NAME.tmp-RUNID`` and, once every file
is there, swaps it in for ``NAME``: one ``renameat2(RENAME_EXCHANGE)`` on Linux, so a reader or a
``kill -9`` at any instant finds the earlier run or the new one, never a mix; elsewhere two
renames, and a crash between them is rolled back by the next writer. The earlier run stays in
place until the swap.

A lock file ``.NAME.lock`` beside the folder, held with ``flock`` for the whole run, refuses a
second writer with an error naming the holder (pid, host, run id). The kernel drops a ``flock``
when its process dies, so the lock of a crashed run is simply taken over, and the leftovers of
crashed runs (temporary and old folders) are removed by the next writer.
"""

from __future__ import annotations

import ctypes
import json
import os
import re
import secrets
import shutil
import socket
import sys
import time
from collections.abc import Collection
from pathlib import Path
from types import TracebackType

try:
    import fcntl
except ImportError:  # Windows: no flock; the staged swap still keeps each run whole
    fcntl = None  # type: ignore[assignment]

__all__ = ["RunDir", "new_run_id"]

_RUN_ID = r"\d{8}T\d{6}Z-[0-9a-f]{6}"


def new_run_id() -> str:
    """A readable, unique id: UTC start time and 24 random bits (``20260102T030405Z-a1b2c3``)."""
    return time.strftime("%Y%m%dT%H%M%SZ", time.gmtime()) + "-" + secrets.token_hex(3)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux ``renameat2``); ``False`` where the system cannot."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except AttributeError:  # glibc < 2.28, musl
        return False
    at_fdcwd, rename_exchange = -100, 2
    if renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (22, 38, 95):  # EINVAL, ENOSYS, EOPNOTSUPP: the file system cannot exchange
        return False
    raise OSError(err, os.strerror(err), str(b))


def _missing_parents(path: Path) -> list[Path]:
    """The ancestors of ``path`` that do not exist, deepest first."""
    missing, folder = [], path.parent
    while not folder.exists():
        missing.append(folder)
        folder = folder.parent
    if not folder.is_dir():
        raise NotADirectoryError(f"cannot create {path}: {folder} is not a directory")
    return missing


class RunDir:
    """Context manager that writes one run into ``path``, whole or not at all.

    Entering takes the lock, removes crashed runs' leftovers, checks what ``path`` holds and
    creates the staging folder :attr:`tmp`, where the run writes its files. A clean exit swaps
    it in; an exception (``KeyboardInterrupt`` included) removes it and any parent folder the
    run created, so an error leaves nothing behind.

    Args:
        path: the output folder (its symlinks are followed: the swap happens at the target).
        overwrite: replace an earlier run in ``path``; without it such a folder is refused.
        run_files: the names a run writes; a folder holding anything else is never replaced.

    Raises:
        BlockingIOError: another process holds the lock (the message names it).
        FileExistsError: ``path`` holds a run and ``overwrite`` is false, holds other files, or
            is a file.
        NotADirectoryError: a parent of ``path`` is a file.
    """

    def __init__(
        self, path: str | os.PathLike, *, overwrite: bool, run_files: Collection[str]
    ) -> None:
        self.path = Path(path)
        self.out = self.path.resolve()
        self.overwrite = overwrite
        self.run_files = frozenset(run_files)
        self.run_id = new_run_id()
        self.tmp = self._sibling("tmp", self.run_id)
        self._lock: int | None = None
        self._created: list[Path] = []

    def _sibling(self, kind: str, run_id: str) -> Path:
        return self.out.with_name(f".{self.out.name}.{kind}-{run_id}")

    def __enter__(self) -> RunDir:
        self._created = _missing_parents(self.out)
        try:
            self.out.parent.mkdir(parents=True, exist_ok=True)
            self._lock = self._acquire()
            self._recover()
            self._check_existing()
            os.mkdir(self.tmp)
        except BaseException:
            self._release()
            raise
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        try:
            if exc_type is None:
                self._swap()
        finally:
            self._release()

    # -- the lock ----------------------------------------------------------------------------
    @property
    def lock_path(self) -> Path:
        return self.out.with_name(f".{self.out.name}.lock")

    def _acquire(self) -> int | None:
        if fcntl is None:
            return None
        while True:
            fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _holder(fd)
                os.close(fd)
                raise BlockingIOError(
                    f"{self.path} is being written by another torchfuzzy run ({holder}); wait "
                    "for it to end or choose another output folder"
                ) from None
            # The last holder unlinks the file before unlocking: a lock on an unlinked inode
            # guards nothing, so open the path again.
            try:
                same = os.stat(self.lock_path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        holder = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "run_id": self.run_id,
            "since": time.strftime("%Y-%m-%d %H:%M:%S"),
        }
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps(holder).encode())
        return fd

    def _release(self) -> None:
        """Remove the staging folder and the parents this run created; drop the lock."""
        shutil.rmtree(self.tmp, ignore_errors=True)
        if self._lock is not None:
            self.lock_path.unlink(missing_ok=True)
            os.close(self._lock)
            self._lock = None
        for folder in self._created:  # deepest first; one holding anything (the run) stays
            try:
                folder.rmdir()
            except OSError:
                break

    # -- the folder --------------------------------------------------------------------------
    def _leftovers(self, kind: str) -> list[Path]:
        pattern = re.compile(re.escape(f".{self.out.name}.{kind}-") + _RUN_ID)
        return [p for p in self.out.parent.iterdir() if pattern.fullmatch(p.name)]

    def _recover(self) -> None:
        """Undo what crashed runs left (under the lock, so no writer is using it)."""
        for old in self._leftovers("old"):
            if not os.path.lexists(self.out):  # died between the two renames: roll back
                os.rename(old, self.out)
            else:
                shutil.rmtree(old, ignore_errors=True)
        for tmp in self._leftovers("tmp"):
            shutil.rmtree(tmp, ignore_errors=True)

    def _is_run_file(self, name: str) -> bool:
        # or atomic_write's temporary of one, left by a kill before runs were staged
        temp = re.fullmatch(r"\.(.+)\.tmp-\d+", name)
        return name in self.run_files or (temp is not None and temp[1] in self.run_files)

    def _check_existing(self) -> None:
        if not os.path.lexists(self.out):
            return
        if not self.out.is_dir():
            raise FileExistsError(
                f"{self.path} exists and is not a directory; choose another output folder"
            )
        names = sorted(p.name for p in self.out.iterdir())
        foreign = [n for n in names if not self._is_run_file(n)]
        if foreign:
            shown = ", ".join(foreign[:3]) + (", …" if len(foreign) > 3 else "")
            raise FileExistsError(
                f"{self.path} holds files that a torchfuzzy run does not write ({shown}), so it "
                "is never replaced; choose a new or empty output folder"
            )
        if names and not self.overwrite:
            raise FileExistsError(
                f"{self.path} already exists and holds an earlier run; choose another output "
                "folder or replace it with --force (overwrite=True in Python)"
            )

    def _swap(self) -> None:
        self._check_existing()  # a file put into the folder during the run is never removed
        if not os.path.lexists(self.out):
            os.rename(self.tmp, self.out)
        elif not _exchange(self.tmp, self.out):
            old = self._sibling("old", self.run_id)
            os.rename(self.out, old)
            os.rename(self.tmp, self.out)
            shutil.rmtree(old, ignore_errors=True)
        # after an exchange self.tmp holds the earlier run: _release removes it


def _holder(fd: int) -> str:
    """Who holds a lock, from what it wrote into the lock file."""
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        info = json.loads(os.read(fd, 4096))
        return f"pid {info['pid']} on {info['host']}, run {info['run_id']} since {info['since']}"
    except (OSError, ValueError, KeyError, TypeError):
        return "a process that has just started"
