"""Output directories that protect what they hold: one process at a time, nothing overwritten
unless asked.

`claim(directory, outputs, mode)` is what train.py and sweep.py do before they write anything:
it refuses a path that is a file or cannot be written, takes the directory's lock, and then

  mode "new"        refuses a directory that already holds any of `outputs` (naming --resume
                    and --overwrite), so repeating a command never replaces a run;
  mode "overwrite"  deletes those outputs (and nothing else in the directory) first;
  mode "resume"     keeps them.

The lock is `fcntl.flock` on `<directory>/.lock`, which holds the owner's pid, host and start
time: the kernel releases it when the process ends in any way (kill -9 included), so a lock
file left by a dead process is taken over, with a message naming it, and one held by a live
process stops the second one with an error naming the first.
"""
from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
import socket
import sys
import time
from pathlib import Path

LOCK = ".lock"
MODES = ("new", "resume", "overwrite")


class RunDirError(ValueError):
    """An output directory that cannot be used as asked (its message is one line)."""


def mode_of(resume: bool, overwrite: bool) -> str:
    """The claim mode from the CLIs' --resume / --overwrite flags."""
    if resume and overwrite:
        raise RunDirError("--resume and --overwrite exclude each other: continue the run, or start it again")
    return "resume" if resume else "overwrite" if overwrite else "new"


def held(directory: str | Path, outputs: tuple[str, ...]) -> list[str]:
    """The names in `outputs` that exist in `directory`."""
    d = Path(directory)
    return [name for name in outputs if (d / name).exists()]


def _describe(text: str) -> str:
    fields = dict(part.split("=", 1) for part in text.split() if "=" in part)
    return f"pid {fields.get('pid', '?')} on {fields.get('host', '?')}, since {fields.get('since', '?')}"


class Lock:
    """The held lock of one directory; `release()` (or leaving `claim`'s block) frees it."""

    def __init__(self, directory: Path, fd: int):
        self.directory, self._fd = directory, fd

    def release(self) -> None:
        if self._fd is None:
            return
        with contextlib.suppress(OSError):
            os.ftruncate(self._fd, 0)   # an empty lock file: released cleanly, nothing to take over
        fcntl.flock(self._fd, fcntl.LOCK_UN)
        os.close(self._fd)
        self._fd = None


def lock(directory: str | Path, what: str = "run") -> Lock:
    """Take `directory`'s lock (creating the directory), or raise RunDirError naming its holder."""
    d = Path(directory)
    if d.exists() and not d.is_dir():
        raise RunDirError(f"output directory {str(d)!r} is a file; give a directory")
    try:
        d.mkdir(parents=True, exist_ok=True)
        fd = os.open(d / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as e:
        raise RunDirError(f"cannot write to output directory {str(d)!r}: {e.strerror}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 4096, 0).decode(errors="replace")
        os.close(fd)
        raise RunDirError(f"{str(d)!r} is in use by another {what} ({_describe(holder)}); wait for it to "
                          "end or give another --out") from None
    before = os.pread(fd, 4096, 0).decode(errors="replace").strip()
    if before:
        print(f"{d}: taking over the lock of a {what} that ended without releasing it ({_describe(before)})",
              file=sys.stderr)
    stamp = f"pid={os.getpid()} host={socket.gethostname()} since={time.strftime('%Y-%m-%dT%H:%M:%S')}\n"
    os.ftruncate(fd, 0)
    os.pwrite(fd, stamp.encode(), 0)
    return Lock(d, fd)


def claim(directory: str | Path, outputs: tuple[str, ...], mode: str, what: str = "run") -> Lock:
    """Lock `directory` for a run that writes `outputs` there and apply `mode` (module docstring).
    Returns the held lock; the caller releases it when the run ends."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    d = Path(directory)
    lk = lock(d, what)
    try:
        existing = held(d, outputs)
        if mode == "new" and existing:
            raise RunDirError(f"{str(d)!r} already holds a {what} ({', '.join(existing)}); pass --resume to "
                              f"continue it or --overwrite to start again (deletes those), or give another --out")
        if mode == "overwrite":
            for name in existing:
                p = d / name
                shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
    except BaseException:
        lk.release()
        raise
    return lk


def discard_if_empty(directory: str | Path) -> None:
    """Remove `directory` if it holds nothing but its (released) lock file: what a start that
    failed before writing anything leaves behind."""
    d = Path(directory)
    with contextlib.suppress(OSError):
        if d.is_dir() and {p.name for p in d.iterdir()} <= {LOCK}:
            (d / LOCK).unlink(missing_ok=True)
            d.rmdir()
