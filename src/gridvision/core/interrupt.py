"""Ctrl-C inside compiled code (issue 21).

A SIGINT that arrives while a numba kernel runs is raised as KeyboardInterrupt when the
dispatcher next checks for signals, on its way out; CPython then reports the kernel's result
with an exception set as ``SystemError: CPUDispatcher(<function ...>) returned a result with
an exception set``, the KeyboardInterrupt as its cause.  :func:`interrupted` tells such an
error from a real one, so that the command line ends it as an interruption (exit 130, one
line, no traceback) and the sweep does not record it as a failed point.
"""

from __future__ import annotations

import contextlib
import signal
import threading

__all__ = ["interrupted", "ignore_sigint", "sigint_ignored"]


def interrupted(exc: BaseException | None) -> bool:
    """Whether ``exc`` is a KeyboardInterrupt or an error raised because of one (its
    ``__cause__`` / ``__context__`` chain holds one)."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


def ignore_sigint() -> None:
    """In a worker process of a pool: leave Ctrl-C to the parent (a terminal sends SIGINT to the
    whole process group; the parent stops the pool, and no worker prints a traceback)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextlib.contextmanager
def sigint_ignored():
    """SIGINT ignored while the block starts child processes, which keep ignoring it (an ignored
    signal stays ignored across fork and exec, and Python then installs no KeyboardInterrupt
    handler): the LocalCluster's workers.  A Ctrl-C within the block (the cluster's start, about
    a second) is lost; outside the main thread this does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
