# Advisory file locks (fcntl.flock) that let several writers share one cache, and the rule that says
# whether another process's temporary file is stale (its writer is provably gone) or still in flight.
"""Locks of a cache: ``<cache>/locks/<name>.lock``, one per simulated sequence (`fluidgan.generate`).

A writer takes the lock of a sequence before it checks, renders or repairs that sequence's samples,
so two writers on one cache (two generate runs, generate beside a training run's prepare_data) split
the sequences between them instead of rendering them twice, and a writer that finds every remaining
sequence locked waits, saying which lock, which process holds it and since when.

Stale-lock rule: flock locks belong to the open file, so the kernel drops them when their holder
exits or is killed; a lock file left behind by a killed writer is not held and never blocks anyone.
The holder's pid, host and start time are written into the file after locking (for the message only).

Temporaries (`fluidgan.report.atomic_path`) carry the writer's process token `<host>-<pid>-<random>`.
One of them is stale when its writer is provably gone: on this host, no process has that pid; on
another host, the writer's owner lock (``locks/owners/<token>.lock``, held for the writer's life) is
not held. Anything else is left alone.
"""
from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import sys
import time
from pathlib import Path

from fluidgan.report import process_token


class LockTimeout(TimeoutError):
    pass


def _holder(path: Path) -> str:
    try:
        h = json.loads(path.read_text() or "{}")
    except (OSError, ValueError):
        return "another process"
    since = time.strftime("%H:%M:%S", time.localtime(h.get("since", 0)))
    return f"pid {h.get('pid', '?')} on {h.get('host', '?')} ({h.get('what', 'a writer')}, since {since})"


class FileLock:
    """An exclusive flock on `path` (created, with its folder). `what` describes the holder in the
    wait message another process prints. Use as a context manager or with acquire/release."""

    def __init__(self, path: str | os.PathLike, what: str = "a cache writer"):
        self.path, self.what, self._fd = Path(path), what, None

    def acquire(self, blocking: bool = True, timeout: float | None = None, message=None,
                poll: float = 0.05) -> bool:
        """Take the lock. blocking=False: return False at once when another process holds it.
        blocking: wait (at most `timeout` s, then LockTimeout); before waiting, `message(text)` (default:
        print to stderr) is told what is waited for, and again every 60 s."""
        if self._fd is not None:
            return True
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
        start, told = time.monotonic(), None
        try:
            while True:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except OSError as e:
                    if e.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                        raise
                if not blocking:
                    os.close(fd)
                    return False
                now = time.monotonic()
                if timeout is not None and now - start > timeout:
                    raise LockTimeout(f"gave up after {timeout:g} s waiting for {self.path}, held by "
                                      f"{_holder(self.path)}")
                if told is None or now - told > 60:
                    text = (f"waiting for {self.path}: held by {_holder(self.path)}; this writer goes "
                            "on when it is released")
                    (message or (lambda t: print(t, file=sys.stderr, flush=True)))(text)
                    told = now
                time.sleep(poll)
        except BaseException:
            if fd is not None and self._fd is None:
                try:
                    os.close(fd)
                except OSError:
                    pass
            raise
        self._fd = fd
        info = json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "what": self.what,
                           "since": time.time()}).encode()
        os.ftruncate(fd, 0)
        os.pwrite(fd, info, 0)
        return True

    def release(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            try:
                os.ftruncate(fd, 0)
            except OSError:
                pass
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)

    @property
    def held(self) -> bool:
        return self._fd is not None

    def __enter__(self):
        self.acquire()
        return self

    def __exit__(self, *exc):
        self.release()


_OWNER_LOCKS: dict[tuple[str, int], FileLock] = {}


def hold_owner_lock(locks_dir: Path) -> None:
    """Hold `locks_dir/owners/<process token>.lock` for the rest of this process's life, so writers on
    other hosts can tell its temporaries from a dead writer's."""
    key = (str(locks_dir), os.getpid())
    if key not in _OWNER_LOCKS:
        lock = FileLock(Path(locks_dir) / "owners" / f"{process_token()}.lock", "a cache writer")
        lock.acquire(blocking=False)
        _OWNER_LOCKS[key] = lock


def owner_alive(token: str, locks_dir: Path) -> bool:
    """False only when the writer named by `token` (see `fluidgan.report.process_token`) is provably
    gone: on this host its pid does not exist; elsewhere its owner lock exists and is not held."""
    parts = token.rsplit("-", 2)  # host (may hold dashes), pid, random
    if len(parts) != 3 or not parts[1].isdigit():
        return True
    pid = int(parts[1])
    if parts[0] == process_token().rsplit("-", 2)[0]:
        if pid == os.getpid():
            return token == process_token()  # a token of this pid from before a fork/exec is gone
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True
    lock_file = Path(locks_dir) / "owners" / f"{token}.lock"
    if not lock_file.is_file():
        return True
    probe = FileLock(lock_file)
    if probe.acquire(blocking=False):
        probe.release()
        return False
    return True
