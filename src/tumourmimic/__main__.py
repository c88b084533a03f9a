"""``python -m tumourmimic`` and the ``tumourmimic`` script: the command line.

:func:`run` first makes SIGINT and SIGTERM quiet for the start-up (importing the command
modules pulls in numpy, numba, matplotlib and can take seconds): a signal then prints the
one line every command prints when it is interrupted and exits with 130 / 143, instead
of a KeyboardInterrupt traceback. Once a command runs, :mod:`tumourmimic.cli.interrupts`
takes over.
"""

import signal
import sys


def _interrupted_during_start_up(signum, frame):
    sys.stderr.write(f"tumourmimic: interrupted by {signal.Signals(signum).name}: "
                     "nothing written\n")
    raise SystemExit(128 + signum)


def run() -> None:
    """Run the command line (what the ``tumourmimic`` script calls)."""
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, _interrupted_during_start_up)
    from tumourmimic.cli import main

    main()


if __name__ == "__main__":
    run()
