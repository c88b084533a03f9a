r"""The paced 1 kHz cycle in a process of its own: records in shared memory, a message pipe.

A worker thread shares the interpreter lock with the runner: whenever the runner holds it
(an ILC update, metrics, a long numpy call) the cycle waits, and on a loaded machine the
scheduler may leave the runner preempted with the lock held. A forked child has its own
interpreter: the cycle, pinned to a core and SCHED_FIFO where allowed
(:func:`~tumourmimic.realtime.scheduler.claim_realtime`), never waits for the runner.

What the two processes share:

- per ``run`` call, a :class:`JobFile`: the reference and the record arrays of that call
  in a file on ``/dev/shm`` (tmpfs) mapped by both (the runner creates it before it
  posts the job, the child maps it between two cycles, right after a command has left,
  so mapping it never delays a command);
- :func:`shared_array`: anonymous shared memory made before the fork (the timing
  statistics, and :data:`CTL_SIZE` control slots: the job being run and its progress);
- a duplex pipe of small pickled messages. Runner -> child: ``("job", id, path, n, t0,
  started_tripped)``, ``("estop", t_s)``, ``("snapshot",)``, ``("close",)``. Child ->
  runner: ``("done", id, state)`` when a job ends, ``("snapshot", stats)``,
  ``("final", state)`` before it exits, ``("error", text)``.

The child ignores SIGINT and SIGTERM (the runner handles them and stops it) and ends on
its own when the runner's process is gone. Where ``os.fork`` does not exist the loop keeps
the worker thread.
"""

from __future__ import annotations

import mmap
import os
import tempfile
from pathlib import Path

import numpy as np

#: Control slots (float64) shared with the child.
CTL_JOB_ID = 0      # id of the job the child is running (-1: none)
CTL_JOB_I = 1       # rows of that job recorded so far
CTL_SIZE = 4

#: Where job files go: tmpfs where there is one (no disk I/O), else the temporary folder.
SHM_DIR = "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else None

CAN_FORK = hasattr(os, "fork")


def shared_array(n: int) -> np.ndarray:
    """A float64 array of ``n`` zeros in anonymous shared memory (shared with later forks).

    Pages are only allocated when first written.
    """
    buf = mmap.mmap(-1, max(8, 8 * int(n)))
    return np.frombuffer(buf, dtype=np.float64, count=int(n))


class JobFile:
    """The arrays of one ``run`` call in a shared file: ``ref`` (n, 4, 3) and the records.

    ``layout`` maps name -> shape tail; the file holds them one after another, float64.
    """

    def __init__(self, path: str | os.PathLike[str], n: int, layout: dict[str, tuple[int, ...]],
                 *, create: bool):
        self.path = Path(path)
        self.n = int(n)
        sizes = {name: self.n * int(np.prod(tail)) for name, tail in layout.items()}
        total = sum(sizes.values())
        mode = "w+" if create else "r+"
        self._map = np.memmap(self.path, dtype=np.float64, mode=mode, shape=(max(1, total),))
        self.arrays: dict[str, np.ndarray] = {}
        at = 0
        for name, tail in layout.items():
            self.arrays[name] = self._map[at:at + sizes[name]].reshape((self.n, *tail))
            at += sizes[name]

    @classmethod
    def create(cls, n: int, layout: dict[str, tuple[int, ...]]) -> JobFile:
        """A new zero-filled job file (the runner's side)."""
        fd, name = tempfile.mkstemp(prefix="tumourmimic-io-", suffix=".f64", dir=SHM_DIR)
        os.close(fd)
        return cls(name, n, layout, create=True)

    def release(self) -> None:
        """Drop this side's mapping (the arrays must not be used afterwards)."""
        self.arrays = {}
        mm = getattr(self._map, "_mmap", None)
        self._map = None  # type: ignore[assignment]
        if mm is not None:
            try:
                mm.close()
            except BufferError:  # a view is still alive somewhere: the GC unmaps it later
                pass

    def unlink(self) -> None:
        """Remove the file (the runner, once the child has finished the job)."""
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass
