"""Small file-system helpers shared by the commands' outputs."""

from __future__ import annotations

import contextlib
import io
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from cacto_cli.errors import InvalidArgument, UserInputError


def ensure_dir(path: str | os.PathLike[str], argument: str = "out_dir") -> Path:
    """Create ``path`` (and its parents) if needed; a failure is an :class:`InvalidArgument` naming it."""
    target = Path(path)
    try:
        target.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        message = f"cannot create the directory ({exc.strerror or exc})"
        raise InvalidArgument(argument, message, item=str(target)) from None
    return target


def fsync_dir(directory: str | os.PathLike[str]) -> None:
    """Make a rename in ``directory`` durable (where the platform lets a directory be opened)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def current_umask() -> int:
    """The process's umask, read without changing it (``/proc``), else by setting and restoring it."""
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def temporary_file(target: str | os.PathLike[str]) -> tuple[int, str]:
    """A new file next to ``target`` for an atomic replace: an unpredictable name, opened exclusively
    (a planted symlink is never followed), with the mode a file the user creates gets (0666 less the
    umask, as other tools write), not mkstemp's private 0600, so a shared run directory is readable."""
    target = Path(target)
    fd, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    with contextlib.suppress(OSError):  # a file system without modes: what mkstemp gave stays
        os.fchmod(fd, 0o666 & ~current_umask())
    return fd, name


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Replace ``path`` by ``data`` all at once: a :func:`temporary_file` in the same directory,
    fsynced, renamed."""
    target = Path(path)
    fd, tmp_name = temporary_file(target)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp_name, target)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
    fsync_dir(target.parent)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """:func:`atomic_write_bytes` of UTF-8 text."""
    atomic_write_bytes(path, text.encode("utf-8"))


def check_writable(directory: str | os.PathLike[str]) -> None:
    """Refuse a directory that no file can be created in (a one-line UserInputError naming it).

    Tried by creating and removing a file: permission bits say nothing on a read-only mount, or
    for root.
    """
    folder = Path(directory)
    try:
        fd, name = tempfile.mkstemp(prefix=".cacto-write-test.", suffix=".tmp", dir=folder)
    except OSError as exc:
        raise UserInputError(f"{folder}: cannot write here ({exc.strerror or exc})") from None
    os.close(fd)
    Path(name).unlink(missing_ok=True)


def remove_stale_temporaries(directory: str | os.PathLike[str]) -> int:
    """Delete the ``.<name>.*.tmp`` files that writes killed mid-way left in ``directory``."""
    removed = 0
    folder = Path(directory)
    if not folder.is_dir():
        return 0
    for entry in folder.iterdir():
        if entry.name.startswith(".") and entry.name.endswith(".tmp") and entry.is_file():
            entry.unlink(missing_ok=True)
            removed += 1
    return removed


class LockHeld(UserInputError):
    """Another process holds the lock: ``holder`` is what it wrote there (pid, host, command)."""

    def __init__(self, path: Path, holder: dict[str, object]) -> None:
        pid, host = holder.get("pid", "?"), holder.get("host", "?")
        command = holder.get("command", "")
        what = f" ({command})" if command else ""
        super().__init__(
            f"{path.parent}: in use by process {pid} on {host}{what}; wait for it to finish or stop it"
        )
        self.holder = holder


class DirectoryLock:
    """An exclusive lock on a directory: ``flock`` on a lock file that names the holder.

    The kernel drops the lock when its holder exits, however it exits (``kill -9`` included), so a
    lock file left by a dead process is simply taken over; the file's content (pid, host, command)
    only serves the message of the process that is refused.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._fd: int | None = None

    def acquire(self, command: str = "") -> None:
        """Take the lock or raise :class:`LockHeld` naming its holder."""
        import fcntl
        import json
        import socket
        import sys

        if self._fd is not None:
            return
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise LockHeld(self.path, self.holder()) from None
        holder = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "command": command or " ".join(sys.argv[:2]),
        }
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(holder).encode(), 0)
        self._fd = fd

    def holder(self) -> dict[str, object]:
        """What the lock file says about its holder ({} when unreadable)."""
        import json

        try:
            data = json.loads(self.path.read_text()[:4096])
        except (OSError, ValueError):
            return {}
        return data if isinstance(data, dict) else {}

    def release(self) -> None:
        """Drop the lock (the file stays; the next holder overwrites it)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    @property
    def held(self) -> bool:
        """Whether this object holds the lock."""
        return self._fd is not None


@contextlib.contextmanager
def atomic_text_file(path: str | os.PathLike[str]) -> Iterator[io.StringIO]:
    """A text handle whose content replaces ``path`` atomically when the block ends without error
    (two processes writing the same file leave one whole version, never a mix)."""
    buffer = io.StringIO(newline="")
    yield buffer
    atomic_write_text(path, buffer.getvalue())


# For crash-consistency tests: CACTO_CRASH_AT=<point>[:<n>] kills the process with SIGKILL (no
# clean-up, as a power cut or the OOM killer would) the n-th time (default: the first) a write
# reaches that point. Points: "write <file name>" (its data written, not yet renamed), and the
# steps of a training save: "buffer", "between", "rename", "saved" (see learning/persistence.py).
_CRASH_COUNTS: dict[str, int] = {}


def crash_point(name: str) -> None:
    """Die here when ``CACTO_CRASH_AT`` names this point; a no-op otherwise."""
    spec = os.environ.get("CACTO_CRASH_AT", "")
    if not spec:
        return
    point, _, nth = spec.rpartition(":") if spec.rpartition(":")[2].isdigit() else (spec, "", "")
    if point != name:
        return
    _CRASH_COUNTS[name] = _CRASH_COUNTS.get(name, 0) + 1
    if _CRASH_COUNTS[name] == int(nth or 1):
        import signal

        os.kill(os.getpid(), signal.SIGKILL)
