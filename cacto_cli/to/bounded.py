"""A solver call bounded in wall-clock time by running it in a forked child process.

fatrop has no time limit and ignores CasADi's ``iteration_callback``, so the only way to stop it
at ``to.max_seconds`` in the caller's process is to solve in a child that can be killed. The child
is a ``fork`` of the caller: it inherits the built solver, so nothing is rebuilt and the numbers are
those of an in-process call. The result comes back through a pipe as a JSON header (the solver's
statistics) followed by the raw float64 arrays.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import select
import signal
import struct
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

# The statistics the engine reads from ``Function.stats()`` after a solve.
_STATS_KEYS = ("return_status", "iter_count", "success")


def fork_available() -> bool:
    """Whether this platform can fork (Linux and macOS)."""
    return hasattr(os, "fork")


def in_bounded_worker() -> bool:
    """Whether this process is a TO pool worker, which its parent ends at ``to.max_seconds``.

    The local pool's workers are ``multiprocessing`` children and Ray's are Ray worker processes;
    neither needs a forked child per solve.
    """
    if multiprocessing.parent_process() is not None:
        return True
    ray = sys.modules.get("ray")
    if ray is None:
        return False
    try:
        return bool(ray.is_initialized()) and ray.get_runtime_context().worker.mode == ray.WORKER_MODE
    except Exception:  # an old or partial Ray: assume the caller's process is not a worker
        return False


def _stats_subset(stats: dict[str, Any]) -> dict[str, Any]:
    subset = {key: stats[key] for key in _STATS_KEYS if key in stats}
    fatrop = stats.get("fatrop")
    if isinstance(fatrop, dict) and "return_flag" in fatrop:
        subset["fatrop"] = {"return_flag": int(fatrop["return_flag"])}
    return subset


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        written = os.write(fd, view)
        view = view[written:]


def _child(
    fd: int, call: Callable[[], Sequence[Any]], stats: Callable[[], dict[str, Any]], keep: Sequence[int]
) -> None:
    try:
        try:
            out = call()
            arrays = [np.ascontiguousarray(np.asarray(out[i], dtype=float).reshape(-1)) for i in keep]
            header: dict[str, Any] = {"stats": _stats_subset(stats()), "sizes": [a.size for a in arrays]}
        except RuntimeError as exc:
            arrays, header = [], {"error": str(exc)}
        text = json.dumps(header, default=str).encode()
        _write_all(fd, struct.pack("<Q", len(text)) + text + b"".join(a.tobytes() for a in arrays))
    finally:
        os._exit(0)  # no atexit handlers, no flushing of the parent's buffers twice


def _read_until(fd: int, deadline: float) -> bytes | None:
    """Everything the child writes before it closes the pipe; None when the deadline comes first."""
    chunks: list[bytes] = []
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return None
        ready, _, _ = select.select([fd], [], [], left)
        if not ready:
            return None
        chunk = os.read(fd, 1 << 20)
        if not chunk:
            return b"".join(chunks)
        chunks.append(chunk)


def call_bounded(
    call: Callable[[], Sequence[Any]],
    stats: Callable[[], dict[str, Any]],
    keep: Sequence[int],
    seconds: float,
) -> tuple[list[np.ndarray], dict[str, Any]] | None:
    """Run ``call`` in a forked child for at most ``seconds``.

    Returns the outputs numbered ``keep`` (flattened) and the solver's statistics, or None when the
    child was killed at the limit. A RuntimeError of the call is raised again here.
    """
    read_fd, write_fd = os.pipe()
    with warnings.catch_warnings():
        # Python warns that forking a threaded process may deadlock; the child only runs the
        # solver (no locks of the parent's threads are taken) and then _exit()s.
        warnings.simplefilter("ignore", DeprecationWarning)
        pid = os.fork()
    if pid == 0:
        os.close(read_fd)
        _child(write_fd, call, stats, keep)
    os.close(write_fd)
    data: bytes | None = None
    try:
        data = _read_until(read_fd, time.monotonic() + seconds)
    finally:
        # Past the limit, or interrupted (Ctrl-C, SIGTERM): the child never outlives the call.
        os.close(read_fd)
        if data is None:
            os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
    if data is None:
        return None
    if len(data) < 8:
        raise RuntimeError("the solver's child process ended without a result")
    (length,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8 : 8 + length])
    if "error" in header:
        raise RuntimeError(header["error"])
    raw = np.frombuffer(data[8 + length :], dtype=float)
    arrays, offset = [], 0
    for size in header["sizes"]:
        arrays.append(raw[offset : offset + size].copy())
        offset += size
    return arrays, header["stats"]
