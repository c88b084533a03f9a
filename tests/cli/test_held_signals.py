"""A signal inside a held section waits for the section's end, then stops the command."""

from __future__ import annotations

import os
import signal
import threading

import pytest

from tumourmimic import held_signals
from tumourmimic.cli.interrupts import Interrupted, InterruptGuard


def _send_and_wait(signum: int) -> None:
    """Send ``signum`` to this process and give the handler a chance to run."""
    os.kill(os.getpid(), signum)
    for _ in range(1000):  # the Python handler runs between bytecodes of the main thread
        pass


@pytest.mark.parametrize("signum, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_in_a_held_section_is_raised_when_it_ends(signum, status):
    guard = InterruptGuard()
    steps = []
    with guard.installed(), pytest.raises(Interrupted) as caught:
        with held_signals.held():
            _send_and_wait(signum)
            steps.append("first half")
            with held_signals.held():  # nested: only the outermost end raises
                steps.append("inner")
            steps.append("second half")
        steps.append("after")  # never reached
    assert steps == ["first half", "inner", "second half"]
    assert caught.value.exit_status == status
    assert not held_signals.active()


def test_outside_a_held_section_the_signal_raises_at_once():
    guard = InterruptGuard()
    steps = []
    with guard.installed(), pytest.raises(Interrupted):
        _send_and_wait(signal.SIGTERM)
        steps.append("after")
    assert steps == []


def test_a_signal_delivered_to_another_thread_is_held_as_well():
    """The reason the section is not a signal mask: the kernel may deliver the signal to
    any thread that does not block it; Python runs the handler in the main thread."""
    guard = InterruptGuard()
    steps = []
    with guard.installed(), pytest.raises(Interrupted):
        with held_signals.held():
            signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
            try:
                sender = threading.Thread(target=os.kill, args=(os.getpid(), signal.SIGTERM))
                sender.start()
                sender.join()
                for _ in range(1000):
                    pass
                steps.append("held")
            finally:
                signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})
            for _ in range(1000):
                pass
            steps.append("still held")
    assert steps == ["held", "still held"]


def test_without_the_guard_nothing_is_deferred():
    """Library use: the handler in place acts as always (here Python's KeyboardInterrupt)."""
    # Python's own handler, also when pytest was started in the background (SIGINT ignored)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt), held_signals.held():
            _send_and_wait(signal.SIGINT)
            raise AssertionError("not reached: KeyboardInterrupt is raised at once")
    finally:
        signal.signal(signal.SIGINT, previous)


class _SignalsWhileFinalised:
    """An object whose finaliser receives the signal: Python cannot raise it there."""

    def __del__(self):
        _send_and_wait(signal.SIGTERM)


def test_a_signal_swallowed_by_a_finaliser_is_raised_at_the_next_checkpoint():
    guard = InterruptGuard()
    with guard.installed():
        obj = _SignalsWhileFinalised()
        del obj  # the handler raises inside __del__: printed nowhere, the flag is set
        assert guard.signal_name == "SIGTERM"
        with pytest.raises(Interrupted) as caught:
            held_signals.checkpoint()
        assert caught.value.exit_status == 143
    held_signals.checkpoint()  # no guard installed: nothing to raise
