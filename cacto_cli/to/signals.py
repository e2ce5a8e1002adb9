"""Signals around the TO workers: who stops a phase on Ctrl-C and SIGTERM (the parent, which polls
``should_stop``), and that a worker never outlives the process that started it."""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
from collections.abc import Iterator


def ignore_interrupts() -> None:
    """Ctrl-C reaches the whole process group; the parent decides how to stop, so a worker must not
    die of it mid-task."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def die_with_parent(parent_pid: int) -> None:
    """Have the kernel kill this process when the parent dies, even inside a solve (Linux)."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            pr_set_pdeathsig = 1
            ctypes.CDLL("libc.so.6").prctl(pr_set_pdeathsig, signal.SIGKILL)
    if os.getppid() != parent_pid:  # the parent died before the line above took effect
        os._exit(0)


@contextlib.contextmanager
def signal_handlers_kept() -> Iterator[None]:
    """Keep the caller's SIGINT and SIGTERM handlers: ``ray.init`` installs its own SIGTERM handler
    (which exits), and training's handler must go on writing a checkpoint first."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in saved.items():
            if handler is not None:
                signal.signal(sig, handler)
