"""One exception family for every mistake a user can make.

The CLI turns a :class:`TumourMimicError` into one line on stderr and exit status 2;
anything else is a bug and keeps its traceback.
"""

from __future__ import annotations


class TumourMimicError(Exception):
    """Base of all user-facing errors.

    Parameters
    ----------
    message : str
        What was wrong and what is allowed.
    source : str, optional
        The file, parameter or option the problem was found in.
    line : int, optional
        1-based line number inside ``source``, where that makes sense.
    parameter : str, optional
        The library parameter (argument or field name) that was wrong, so that a caller
        such as the CLI can name the option or key its user typed instead.
    """

    def __init__(self, message: str, *, source: str | None = None, line: int | None = None,
                 parameter: str | None = None):
        self.message = message
        self.source = source
        self.line = line
        self.parameter = parameter
        super().__init__(self.__str__())

    def __str__(self) -> str:
        where = ""
        if self.source is not None:
            where = f"{self.source}"
            if self.line is not None:
                where += f", line {self.line}"
            where += ": "
        return where + self.message


class TraceFormatError(TumourMimicError):
    """A motion trace file that cannot be read as a trace."""


class MotionParameterError(TumourMimicError):
    """A breathing-model or waveform parameter outside what is allowed."""


class InfeasibleMotionError(TumourMimicError):
    """A motion the rig cannot perform (workspace, speed, acceleration, flow)."""


class RigParameterError(TumourMimicError):
    """An invalid rig-parameter file or value; ``source`` names the TOML key."""


class ControllerParameterError(TumourMimicError):
    """An invalid controller or ILC setting."""


class LearnedCorrectionError(TumourMimicError):
    """A learned-correction file that does not belong to this motion, rig or rate."""


class ResultsFileError(TumourMimicError):
    """A results file that cannot be written or read."""
