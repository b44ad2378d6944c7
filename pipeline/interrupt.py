"""Ctrl-C that cannot be lost: SIGINT raises KeyboardInterrupt as usual and also sets a flag.

A KeyboardInterrupt raised while a library runs Python code it guards (a finaliser, a native
extension checking signals and discarding the error) is swallowed there; the flag is not, and
the orchestrator's loops check it. ``install()`` is called first thing by the CLI and by
``run_pipeline``; it only acts in the main thread. Inside ``deferred()`` SIGINT only sets the
flag: a loop that checks ``interrupted()`` on every turn then reacts between two turns, never in
the middle of one (a live feed's first Ctrl-C ends its stream cleanly, wherever it lands).
"""
from __future__ import annotations

import contextlib
import signal
import threading

__all__ = ["install", "restore", "interrupted", "clear", "deferred", "install_terminate", "restore_terminate",
           "terminated"]

_flag = threading.Event()


def _handler(signum, frame):
    _flag.set()
    raise KeyboardInterrupt


def install():
    """Install the handler (main thread only); returns the previous one, or None if nothing changed."""
    if threading.current_thread() is not threading.main_thread():
        return None
    before = signal.getsignal(signal.SIGINT)
    if before is _handler or before == signal.SIG_IGN:
        return None
    signal.signal(signal.SIGINT, _handler)
    return before


_terminated = threading.Event()


def _terminate(signum, frame):
    _terminated.set()
    _flag.set()
    raise KeyboardInterrupt


def terminated() -> bool:
    """The interruption was SIGTERM (exit status 143), not Ctrl-C (130)."""
    return _terminated.is_set()


def install_terminate():
    """SIGTERM (a service manager, ``kill``) stops a run as Ctrl-C does -- every stage stopped,
    the output finalised, the summary printed -- and the run exits 143 (:func:`terminated`);
    without it the run's stage processes outlived it and its output was never finalised. Main
    thread only, and only over the default disposition; returns the previous one (None if
    nothing changed)."""
    if threading.current_thread() is not threading.main_thread():
        return None
    before = signal.getsignal(signal.SIGTERM)
    if before != signal.SIG_DFL:
        return None
    signal.signal(signal.SIGTERM, _terminate)
    return before


def restore_terminate(before) -> None:
    restore(before, signal.SIGTERM)


def restore(before, signum: int = signal.SIGINT) -> None:
    """Put back the disposition of ``signum`` that install() (or install_terminate()) returned."""
    if before is not None and threading.current_thread() is threading.main_thread():
        signal.signal(signum, before)


def interrupted() -> bool:
    return _flag.is_set()


def clear() -> None:
    _flag.clear()


def _flag_only(signum, frame):
    _flag.set()


@contextlib.contextmanager
def deferred():
    """While inside (main thread only, with :func:`install`'s handler in place): SIGINT sets the
    flag and raises nothing. A SIGINT that the process ignores (started in the background by a
    shell) stays ignored."""
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGINT) is not _handler:
        yield
        return
    before = signal.signal(signal.SIGINT, _flag_only)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, before)
