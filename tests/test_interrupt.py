"""Ctrl-C handling of the orchestrator's main thread (pipeline.interrupt)."""
import os
import signal
import time

import pytest

from pipeline import interrupt


def _sigint():
    os.kill(os.getpid(), signal.SIGINT)
    for _ in range(50):                     # the handler runs between two bytecodes of this thread
        time.sleep(0.01)


def test_inside_deferred_ctrl_c_only_sets_the_flag_and_outside_it_raises_again():
    """A live feed's supervisor loop takes Ctrl-C between two turns: inside ``deferred()``
    SIGINT sets the flag and raises nothing; after it, the installed handler raises again."""
    original = signal.signal(signal.SIGINT, signal.default_int_handler)   # whatever an earlier test left
    interrupt.install()
    try:
        interrupt.clear()
        with interrupt.deferred():
            _sigint()
            assert interrupt.interrupted()
        interrupt.clear()
        with pytest.raises(KeyboardInterrupt):
            _sigint()
        assert interrupt.interrupted()
    finally:
        interrupt.clear()
        signal.signal(signal.SIGINT, original)


def test_an_ignored_sigint_stays_ignored_inside_deferred():
    """A process started in the background by a shell ignores SIGINT: the live loop keeps it so."""
    original = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        assert interrupt.install() is None               # ignored: left as it is
        interrupt.clear()
        with interrupt.deferred():
            assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN
            _sigint()
        assert not interrupt.interrupted()
    finally:
        interrupt.clear()
        signal.signal(signal.SIGINT, original)
