r"""Fault injection into the digital twin: broken sensors, lost supply, a stuck valve.

A fault acts on the plant side of the ports only (this module imports nothing of the
controller): on the sensor vector the controller reads, on the valve vector the valves
receive, or on the twin's packed parameters (:func:`tumourmimic.twin._kernels.pack_params`).
The physics kernel itself is untouched. The compiled closed loop calls, per control
sample ``k`` at time ``t_k`` (s, from the start of the run):

.. code-block:: text

    apply_param_faults(faults, t_k, base_params, params)   # before the twin advances
    apply_valve_faults(faults, t_k, u_cmd, u_valve)         # command -> what the valves get
    apply_sensor_faults(faults, t_k+1, params, sensors)     # after the readings are taken

Faults (``NAME[:TARGET][@TIME_S]`` on the command line, see :func:`parse_fault`):

``pressure-dropout`` (target a chamber, default 3A)
    the chamber's pressure sensor reads :data:`DROPOUT_READING_PA` (0 Pa absolute, the
    ADC floor of a broken wire) from ``t`` on.
``pressure-freeze`` (default 3A)
    the sensor keeps the reading it had at ``t``.
``encoder-skip`` (target alpha or beta, default alpha)
    the encoder loses :data:`ENCODER_SKIP_COUNTS` counts at ``t`` (a step of the reading by
    that many quanta ``2 pi / counts_per_rev``), again every :data:`ENCODER_SKIP_REPEAT_S`
    seconds.
``supply-loss`` (no target)
    the supply pressure falls linearly from its value to ambient over
    :data:`SUPPLY_DECAY_S` (50 ms) from ``t`` on (entry ``G_P_SUPPLY`` and its reciprocal).
``valve-stuck`` (target a valve, default 3A)
    the valve's input is :data:`STUCK_VALVE_INPUT` (+0.8: supply side open) from ``t`` on,
    whatever the command; the spool follows with its own lag.

The packed fault table is a float64 array of shape ``(n, NFAULT)``, one row per fault,
columns ``F_*``; the columns after ``F_HELD`` are the fault's own state (kept across the
consecutive runs of one closed loop).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from tumourmimic._kernel_cache import guard_kernel_cache
from tumourmimic._layout import Slots
from tumourmimic.errors import TumourMimicError
from tumourmimic.rig import ports
from tumourmimic.rig.params import VALVE_NAMES
from tumourmimic.rig.ports import SENSOR_PRESSURE0
from tumourmimic.twin import _kernels as tk

FAULT_NAMES = ("pressure-dropout", "pressure-freeze", "encoder-skip", "supply-loss",
               "valve-stuck")
KIND_DROPOUT, KIND_FREEZE, KIND_ENCODER_SKIP, KIND_SUPPLY_LOSS, KIND_VALVE_STUCK = range(5)

#: Time of a fault given without ``@TIME_S``, s after the end of the lead-in.
DEFAULT_DELAY_AFTER_LEAD_S = 2.0
#: Reading of a dropped-out pressure sensor, Pa absolute (ADC floor, a broken wire).
DROPOUT_READING_PA = 0.0
#: Counts an encoder loses at each skip.
ENCODER_SKIP_COUNTS = 100.0
#: Interval between repeated skips, s.
ENCODER_SKIP_REPEAT_S = 0.5
#: Supply decay time to ambient, s (linear).
SUPPLY_DECAY_S = 0.05
#: Input of a stuck valve (+: supply side open).
STUCK_VALVE_INPUT = 0.8

_DEFAULT_TARGET = {"pressure-dropout": "3A", "pressure-freeze": "3A", "encoder-skip": "alpha",
                   "supply-loss": "", "valve-stuck": "3A"}
_ENCODERS = ("alpha", "beta")

_f = Slots("F_")
F_KIND = _f()          # KIND_*
F_TARGET = _f()        # chamber/valve index 0..5 or encoder 0 (alpha), 1 (beta); 0: none
F_T_START = _f()       # s, onset (time from the start of the run)
F_VALUE = _f()         # dropout reading Pa; skip counts; stuck input; supply decay time s
F_REPEAT_S = _f()      # s, repeat interval of an encoder skip (0: once)
F_HELD = _f()          # state: frozen reading (NaN until the onset)
F_COUNT = _f()         # state: encoder skips so far
NFAULT = _f.size


@dataclass(frozen=True)
class FaultSpec:
    """One fault: its name, target and onset.

    Attributes
    ----------
    name : one of :data:`FAULT_NAMES`
    target : chamber/valve name ("1A" .. "3B"), encoder ("alpha", "beta") or "" (supply)
    time_s : float or None, s from the start of the run; None for the default (2 s after
        the lead-in, filled in by the runner with :meth:`at`)
    """

    name: str
    target: str
    time_s: float | None = None

    def at(self, time_s: float) -> FaultSpec:
        """This fault with its onset set (when none was given)."""
        return self if self.time_s is not None else FaultSpec(self.name, self.target, time_s)

    def label(self) -> str:
        """``NAME:TARGET@TIME`` as the user would write it."""
        tgt = f":{self.target}" if self.target else ""
        when = "" if self.time_s is None else f"@{self.time_s:g}"
        return f"{self.name}{tgt}{when}"

    def as_dict(self) -> dict[str, object]:
        """For the run summary."""
        return {"name": self.name, "target": self.target or None, "t_s": self.time_s}


class FaultSpecError(TumourMimicError):
    """A ``--fault`` that names no known fault, target or time."""


def parse_fault(text: str) -> FaultSpec:
    """Parse ``NAME[:TARGET][@TIME_S]`` (e.g. ``valve-stuck:2B@7.5``, ``supply-loss``).

    Raises
    ------
    FaultSpecError
        Naming the known faults and targets.
    """
    raw = text.strip()
    when: float | None = None
    if "@" in raw:
        raw, _, t_text = raw.partition("@")
        try:
            when = float(t_text)
        except ValueError:
            when = math.nan
        if not (math.isfinite(when) and when >= 0.0):
            raise FaultSpecError(f"time {t_text!r} of {text!r} must be a number of seconds "
                                 ">= 0", source="--fault")
    name, _, target = raw.partition(":")
    name = name.strip().lower()
    if name not in FAULT_NAMES:
        raise FaultSpecError(f"unknown fault {name!r}; use one of {', '.join(FAULT_NAMES)} "
                             "as NAME[:TARGET][@TIME_S]", source="--fault")
    target = target.strip() or _DEFAULT_TARGET[name]
    if name == "supply-loss":
        if target:
            raise FaultSpecError("supply-loss takes no target", source="--fault")
    elif name == "encoder-skip":
        target = target.lower()
        if target not in _ENCODERS:
            raise FaultSpecError(f"encoder-skip target {target!r}: use alpha or beta",
                                 source="--fault")
    else:
        target = target.upper()
        if target not in VALVE_NAMES:
            raise FaultSpecError(f"{name} target {target!r}: use one of "
                                 f"{', '.join(VALVE_NAMES)}", source="--fault")
    return FaultSpec(name, target, when)


def pack_faults(faults: list[FaultSpec] | tuple[FaultSpec, ...]) -> np.ndarray:
    """The fault table ``(n, NFAULT)`` of the compiled kernels (onsets must be set)."""
    # NaN until written: a column the packer forgot shows up in the tests.
    table = np.full((len(faults), NFAULT), np.nan)
    for j, f in enumerate(faults):
        if f.time_s is None:
            raise ValueError(f"fault {f.name} has no onset time")
        kind = FAULT_NAMES.index(f.name)
        table[j, F_KIND] = kind
        table[j, F_T_START] = f.time_s
        table[j, F_REPEAT_S] = 0.0
        table[j, F_HELD] = math.nan
        table[j, F_COUNT] = 0.0
        if kind == KIND_ENCODER_SKIP:
            table[j, F_TARGET] = _ENCODERS.index(f.target)
            table[j, F_VALUE] = ENCODER_SKIP_COUNTS
            table[j, F_REPEAT_S] = ENCODER_SKIP_REPEAT_S
        elif kind == KIND_SUPPLY_LOSS:
            table[j, F_TARGET] = 0.0
            table[j, F_VALUE] = SUPPLY_DECAY_S
        else:
            table[j, F_TARGET] = VALVE_NAMES.index(f.target)
            table[j, F_VALUE] = (DROPOUT_READING_PA if kind == KIND_DROPOUT
                                 else STUCK_VALVE_INPUT)
    return table


@nb.njit(cache=True, _nrt=False)
def apply_param_faults(faults: np.ndarray, t: float, base: np.ndarray,
                       params: np.ndarray) -> None:
    """Twin parameters at time ``t`` (s): ``params`` from ``base`` with the faults applied.

    Supply loss: ``p_S(t) = p_0 + (p_S - p_0) max(0, 1 - (t - t_0) / T_decay)`` for
    ``t >= t_0`` (Pa), written to ``G_P_SUPPLY`` with its reciprocal ``G_INV_P_SUPPLY``.
    """
    p_s = base[tk.G_P_SUPPLY]
    p_0 = base[tk.G_P_AMB]
    for j in range(faults.shape[0]):
        if faults[j, F_KIND] == KIND_SUPPLY_LOSS and t >= faults[j, F_T_START]:
            left = max(0.0, 1.0 - (t - faults[j, F_T_START]) / faults[j, F_VALUE])
            p_s = min(p_s, p_0 + (base[tk.G_P_SUPPLY] - p_0) * left)
    params[tk.G_P_SUPPLY] = p_s
    params[tk.G_INV_P_SUPPLY] = 1.0 / p_s


@nb.njit(cache=True, _nrt=False)
def apply_valve_faults(faults: np.ndarray, t: float, u_cmd: np.ndarray,
                       u_valve: np.ndarray) -> None:
    """What the valves receive at time ``t``: the command, a stuck valve's input replaced."""
    for k in range(u_cmd.shape[0]):
        u_valve[k] = u_cmd[k]
    for j in range(faults.shape[0]):
        if faults[j, F_KIND] == KIND_VALVE_STUCK and t >= faults[j, F_T_START]:
            u_valve[int(faults[j, F_TARGET])] = faults[j, F_VALUE]


@nb.njit(cache=True, _nrt=False)
def apply_sensor_faults(faults: np.ndarray, t: float, params: np.ndarray,
                        sensors: np.ndarray) -> None:
    """Readings at time ``t`` (s) with the sensor faults applied, in place (port layout).

    Dropout: the chamber's reading becomes ``F_VALUE`` (Pa). Freeze: the reading taken at
    the first sample at or after the onset is held. Encoder skip: the angle reading is
    lowered by ``F_VALUE`` quanta per skip, one skip at the onset and one every
    ``F_REPEAT_S`` after it (the lost counts stay lost).
    """
    for j in range(faults.shape[0]):
        t0 = faults[j, F_T_START]
        if t < t0:
            continue
        kind = faults[j, F_KIND]
        target = int(faults[j, F_TARGET])
        if kind == KIND_DROPOUT:
            sensors[SENSOR_PRESSURE0 + target] = faults[j, F_VALUE]
        elif kind == KIND_FREEZE:
            if math.isnan(faults[j, F_HELD]):
                faults[j, F_HELD] = sensors[SENSOR_PRESSURE0 + target]
            sensors[SENSOR_PRESSURE0 + target] = faults[j, F_HELD]
        elif kind == KIND_ENCODER_SKIP:
            repeat = faults[j, F_REPEAT_S]
            skips = 1.0
            if repeat > 0.0:
                skips = math.floor((t - t0) / repeat + 1e-9) + 1.0
            faults[j, F_COUNT] = skips
            sensors[target] -= skips * faults[j, F_VALUE] * params[tk.G_ENC_QUANTUM]


guard_kernel_cache(__name__, tk, ports)
