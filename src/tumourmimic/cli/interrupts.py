"""SIGINT and SIGTERM for every command: a prompt stop, the safe state, one line, 130/143.

Every command runs under an :class:`InterruptGuard` (installed by the command group in
:mod:`tumourmimic.cli`). A signal

- while a closed loop is running (between two chunks of the compiled loop, see
  :mod:`tumourmimic.experiment.hooks`) only sets a flag: the run's chunk hook
  (:meth:`InterruptGuard.chunk_hook`) then asks for an e-stop, the rig goes to the safe
  state (valves closed, reference frozen) within one chunk (0.1 s of samples), and the
  command writes the clearly marked interrupted result;
- at any other moment (loading, valve identification, writing files, waiting for
  study workers) raises :class:`Interrupted` at once: every output is written to a
  temporary name and renamed into place only when complete, so nothing is left behind;
- a second signal always raises at once.

The command group turns :class:`Interrupted` into one line on stderr,
``tumourmimic: interrupted by SIGINT: <what happened>``, and exit status 130 (SIGINT) or
143 (SIGTERM), 128 plus the signal number as shells report it. No traceback.

A signal that arrives while a finished folder is being swapped into place
(:func:`tumourmimic.io.atomic.swap_in_progress`) waits for the swap to end. One that
arrives inside a :func:`tumourmimic.held_signals.held` section (a worker process being
started) is raised again when the section ends.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Iterator
from types import FrameType
from typing import Any

from tumourmimic import held_signals
from tumourmimic.io import atomic

#: The signals handled, and the exit status of each.
EXIT_STATUS = {signal.SIGINT: 130, signal.SIGTERM: 143}


class Interrupted(BaseException):
    """A command stopped by SIGINT or SIGTERM (a BaseException, like KeyboardInterrupt)."""

    def __init__(self, signum: int, detail: str = "nothing written"):
        self.signum = int(signum)
        self.detail = detail
        super().__init__(f"interrupted by {self.name}: {detail}")

    @property
    def name(self) -> str:
        """``"SIGINT"`` or ``"SIGTERM"``."""
        return signal.Signals(self.signum).name

    @property
    def exit_status(self) -> int:
        """130 for SIGINT, 143 for SIGTERM."""
        return 128 + self.signum


class InterruptGuard:
    """Signal handlers for one command; see the module docstring."""

    def __init__(self) -> None:
        #: The first signal received (None: none yet).
        self.signum: int | None = None
        self._defer = False
        self._count = 0

    @property
    def signal_name(self) -> str | None:
        """The first signal's name, or None."""
        return None if self.signum is None else signal.Signals(self.signum).name

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if held_signals.active():
            held_signals.defer(signum)  # raised again, here, when the section ends
            return
        self._count += 1
        if self.signum is None:
            self.signum = signum
        if (self._defer and self._count == 1) or atomic.swap_in_progress():
            return  # acted on at the next chunk boundary or check
        raise Interrupted(self.signum)

    @contextlib.contextmanager
    def installed(self) -> Iterator[InterruptGuard]:
        """Handle SIGINT and SIGTERM in this (main) thread until the block ends."""
        if threading.current_thread() is not threading.main_thread():
            yield self
            return
        previous = {s: signal.signal(s, self._handle) for s in EXIT_STATUS}
        previous_hook = sys.unraisablehook

        def unraisable(info: Any) -> None:
            # A signal that lands inside a finaliser (a weakref callback, __del__) raises
            # there, where Python cannot propagate it and would print a traceback. The
            # flag already holds the signal and check() acts on it: print nothing.
            if isinstance(info.exc_value, Interrupted):
                return
            previous_hook(info)

        sys.unraisablehook = unraisable
        try:
            with held_signals.checked_by(self.check):
                yield self
        finally:
            sys.unraisablehook = previous_hook
            for s, handler in previous.items():
                signal.signal(s, handler)

    def chunk_hook(self, chunk: Any) -> str | None:
        """The run's chunk hook: ``"estop"`` once a signal came, else None.

        From its first call on, until :meth:`end_of_run`, a first signal only sets the
        flag: the loop is running and reaches the next chunk boundary within one chunk.
        """
        self._defer = True
        return "estop" if self.signum is not None else None

    def end_of_run(self) -> None:
        """The closed loop has returned: signals raise at once again."""
        self._defer = False

    def check(self, detail: str = "nothing written") -> None:
        """Raise :class:`Interrupted` if a signal came (one that a finaliser swallowed,
        or one that waited for a chunk boundary the run never reached)."""
        if self.signum is not None:
            raise Interrupted(self.signum, detail)


_active: list[InterruptGuard] = []


def active() -> InterruptGuard | None:
    """The guard of the command that is running, if any."""
    return _active[-1] if _active else None


@contextlib.contextmanager
def guarded() -> Iterator[InterruptGuard]:
    """Run a command under a new :class:`InterruptGuard` (the command group does this)."""
    guard = InterruptGuard()
    _active.append(guard)
    try:
        with guard.installed():
            yield guard
    finally:
        _active.remove(guard)
