"""Short sections of work that a signal must not cut in two.

The CLI's signal handler (:class:`tumourmimic.cli.interrupts.InterruptGuard`) raises
:class:`~tumourmimic.cli.interrupts.Interrupted` wherever the main thread happens to be.
A few steps must not stop half-way: starting a worker process, for instance, is two
steps (the process is started, then its start-up data go down a pipe) and a worker left
without its data dies with an ``EOFError`` traceback of its own. Such a step runs inside
:func:`held`; a signal arriving meanwhile is recorded (:func:`defer`) and raised again,
in this thread, the moment the outermost section ends. Blocking the signal with
``pthread_sigmask`` is not enough: a process-directed signal is then delivered to another
thread (a BLAS or pool thread), and Python still runs its handler in the main thread.

A signal can also land where no exception can leave: inside a finaliser (a ``__del__``
or weakref callback), where Python prints it as "unraisable" and goes on. The CLI then
holds the signal as a flag; a long wait (a study waiting for its workers) calls
:func:`checkpoint` now and then, which raises it there.

Without the CLI's handler installed (library use) nothing is deferred: the handler in
place (KeyboardInterrupt, or the default action) behaves as always.
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Callable, Iterator

_depth = 0
_deferred: int | None = None
_checks: list[Callable[[], None]] = []


def active() -> bool:
    """True inside :func:`held` (a handler should then :func:`defer` the signal)."""
    return _depth > 0


def defer(signum: int) -> None:
    """Record ``signum`` to be raised again when the outermost :func:`held` ends."""
    global _deferred
    if _deferred is None:
        _deferred = int(signum)


@contextlib.contextmanager
def held() -> Iterator[None]:
    """Run the block whole; a signal deferred meanwhile is raised again at its end."""
    global _depth, _deferred
    _depth += 1
    try:
        yield
    finally:
        _depth -= 1
        if _depth == 0 and _deferred is not None:
            signum, _deferred = _deferred, None
            signal.raise_signal(signum)


def checkpoint() -> None:
    """Raise a signal that was received but could not be raised where it landed.

    Calls the checks registered with :func:`checked_by` (the CLI registers
    :meth:`~tumourmimic.cli.interrupts.InterruptGuard.check`); without any, nothing.
    """
    for check in list(_checks):
        check()


@contextlib.contextmanager
def checked_by(check: Callable[[], None]) -> Iterator[None]:
    """Register ``check`` for :func:`checkpoint` while the block runs."""
    _checks.append(check)
    try:
        yield
    finally:
        _checks.remove(check)
