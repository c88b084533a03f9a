r"""Safety supervisor: plausibility checks on the readings, latched trip, safe state.

The supervisor runs every control sample right after the controller step. Like the
controller it sees only the sensor vector (:mod:`tumourmimic.rig.ports`), the reference
it passes on, its own NOMINAL rig parameters and the valve commands; it never sees the
plant. On the first failed check it latches a fault code, the channel, the time and the
offending value, and from then on overwrites the valve vector with the safe state.

Checks (sample ``k``, time ``t_k``, control period ``T``; limits from the nominal rig,
see :func:`pack_supervisor_params`)
-----------------------------------------------------------------------------------

1. ``pressure-out-of-range``: a chamber reading outside
   ``[p_0 - 20 kPa, 1.1 p_S + 20 kPa]`` (Pa abs) for :data:`RANGE_SAMPLES` samples in a
   row (a dropped-out sensor, a burst over-pressure). ``1.1 p_S`` allows the +-10 %
   supply tolerance.
2. ``position-jump``: the measured cylinder position (encoder angle through the nominal
   slider-crank ``T1^-1``, or the position sensor) has a second difference
   ``|x_k - 2 x_{k-1} + x_{k-2}|`` above ``a_max T^2 + 4 q_x + 12 sigma_x``: an
   acceleration the pneumatics cannot produce. ``a_max = (A_A (1.1 p_S - p_0) + 10 N) /
   (0.5 m)`` (full supply on one side, ambient on the other, 10 N for gravity and
   friction, half the nominal mass); ``q_x`` the encoder quantum in cylinder space,
   ``sigma_x`` the position noise. About 0.5 mm at 1 kHz; skipped counts beyond that are
   caught at once.
3. ``supply-loss``: a chamber fed hard (``u >= U_HARD``) over the whole window of
   :data:`WINDOW_SAMPLES` samples lost more than :data:`DROP_PA`, and at least one more
   chamber fed now (``u >= U_FED``) lost more than half of that over the window: air
   leaves the fed chambers, so the supply side is below them (one failing chamber alone
   is check 4).
4. ``pressure-falling-while-fed``: one chamber fed hard over the whole window while its
   reading fell by more than :data:`DROP_PA` (valve or line broken, sensor wrong).
5. ``pressure-rising-while-vented``: one chamber vented hard (``u <= -U_HARD``) over the
   window while its reading rose by more than :data:`DROP_PA` above ``p_0 + 20 kPa``
   (valve stuck open to supply).
6. ``pressure-frozen``: a reading bit-identical to the previous one for
   :data:`FREEZE_SAMPLES` samples in a row, where that cannot be a live sensor. Two
   tests, either trips:

   - *noisy sensor*: the reading's own jitter, the running mean of ``|p_k - 2 p_{k-1} +
     p_{k-2}|`` (time constant :data:`FREEZE_JITTER_SAMPLES`), is above the floor below
     (0.2 kPa of noise gives about 0.4 kPa, a noiseless reading on a 50 Pa grid a few
     tens of Pa), and the valve is driven (``|u| >= U_FED``) on each of those samples: a
     live noisy sensor changes almost every sample.
   - *the chamber model*: over the run of identical readings the model's change is
     summed, ``dp = sum T (n / V) (R T_S f(s_k, p) - p V')``, with the identified valve
     map ``f`` (the one the controller uses), the spool position ``s`` as the command
     through a first-order lag of the nominal spool's (``s_k = a s_{k-1} + (1 - a)
     u_{k-1}``, ``a = exp(-T / tau_spool)``: a command that chatters across the dead zone
     leaves the spool inside it), the nominal chamber volume ``V`` at the measured
     position and its change ``V'`` from the measured positions. It trips when ``|dp|``
     exceeds the band ``max(FREEZE_FLOOR_QUANTA q_p, FREEZE_FLOOR_PA) +
     FREEZE_MODEL_TOLERANCE (|flow part| + |volume part|) + |leak part| + (n p / V) A
     q_x``: ``q_p`` the pressure resolution; the leak part is the flow term with the
     valve closed, ``f(0, p)``, which the blocked-piston identification does not pin
     down; ``q_x`` the position's quantum plus four noise sigmas, the error of the
     measured travel. A reading that repeats because the chamber really holds its
     pressure (a pressure loop feeding a chamber exactly as fast as the piston enlarges
     it, the usual case without sensor noise) does not trip: there the flow and the
     volume parts cancel within the band.
7. ``position-out-of-stroke``: a measured position more than 1 mm outside ``[0, L]``.
8. ``tracking-error``: ``|x_d - x_meas| > TRACK_LIMIT_M`` for :data:`TRACK_SAMPLES`
   samples in a row on one cylinder (the loop has lost the piston).

Checks 3-6 compare the reading with the one ``WINDOW_SAMPLES`` earlier, from a ring buffer
in the state; a run counter per chamber says for how many samples the command has been
beyond ``+-U_HARD``. The checks compare against the time window, never a single noisy
sample.

Safe state
----------
All six valves CLOSED (``u = 0``, inside the 5 % dead zone) and the reference frozen (the
loop stops calling the controller). Closing traps the air in both chambers of every
cylinder: each piston sits between two air springs, motion in either direction
compresses the chamber ahead of it, so the piston is decelerated before a stop; nothing
is taken from the supply (which may be the failed part), and nothing the controller
computes from a broken reading reaches the valves. Venting (both chambers to ambient)
would remove those air springs: the gravity load or a stuck-open valve would then push
the piston into a stop unopposed, which is exactly what the safe state must avoid. A
closed chamber does leak (0.2 % of the valve conductance), so the hold lasts seconds,
long enough for the rig to be switched off.

Layouts: parameters ``SP_*``, state ``S_*`` (per chamber ``SPC_*`` at ``S_CH0 + NCH j``,
per cylinder ``SCY_*`` at ``S_CY0 + NCY i``, ring buffer rows ``SR_*`` at
``S_RING + NSR m``), all named with :class:`tumourmimic._layout.Slots`.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from tumourmimic._kernel_cache import guard_kernel_cache
from tumourmimic._layout import Slots
from tumourmimic.control import _kernels
from tumourmimic.control._kernels import valve_flow
from tumourmimic.rig import _kinematics_kernels, ports
from tumourmimic.rig._kinematics_kernels import (
    KN_CRANK,
    N_CR,
    N_KN,
    crank_position,
    pack_kinematics,
)
from tumourmimic.rig.params import VALVE_NAMES, RigParams
from tumourmimic.rig.ports import SENSOR_PRESSURE0, SENSOR_X3

#: Hard drive of a valve, input units: beyond the 5 % dead zone by a wide margin.
U_HARD = 0.6
#: Drive above which a chamber counts as fed or driven (check 3's second chamber, check
#: 6's noisy-sensor test).
U_FED = 0.15
#: Window of the rate checks, samples (20 ms at 1 kHz).
WINDOW_SAMPLES = 20
#: Pressure change across the window that is implausible against the command, Pa.
DROP_PA = 10e3
#: Samples a range violation must persist.
RANGE_SAMPLES = 2
#: Samples of identical readings in a row that may name a frozen sensor.
FREEZE_SAMPLES = 20
#: The model's change must exceed this many pressure quanta (its resolution), 1.
FREEZE_FLOOR_QUANTA = 4.0
#: Pa, the floor when the stated resolution is finer than this; also the jitter above
#: which a reading counts as noisy.
FREEZE_FLOOR_PA = 200.0
#: Relative tolerance of the chamber model's flow and volume parts, 1: the identified
#: valve map is steady-state, the spool a first-order stand-in, the dead volumes and
#: areas nominal.
FREEZE_MODEL_TOLERANCE = 0.25
#: Samples, time constant of the running mean of a reading's jitter.
FREEZE_JITTER_SAMPLES = 100
#: Range margin below ambient and above supply, Pa.
RANGE_MARGIN_PA = 20e3
#: Tracking-error limit, m, and how long it must last, samples.
TRACK_LIMIT_M = 2.5e-3
TRACK_SAMPLES = 50
#: Position beyond the stroke that is implausible, m.
STROKE_MARGIN_M = 1e-3

#: Fault codes (index = code; 0 = none).
FAULT_CODES = ("none", "pressure-out-of-range", "position-jump", "supply-loss",
               "pressure-falling-while-fed", "pressure-rising-while-vented",
               "pressure-frozen", "position-out-of-stroke", "tracking-error",
               "operator-stop")
(CODE_NONE, CODE_RANGE, CODE_JUMP, CODE_SUPPLY, CODE_FED_FALLING, CODE_VENT_RISING,
 CODE_FROZEN, CODE_STROKE, CODE_TRACKING, CODE_OPERATOR) = range(10)
SAFE_STATE = "valves closed"

_RING = 32
_N_CH = 6
_N_CY = 3

# ------------------------------------------------------------------ parameters
# per cylinder
_spy = Slots("SPY_")
SPY_STROKE = _spy()      # m, stroke L
SPY_JUMP = _spy()        # m, limit of the second difference of the measured position
SPY_AREA_A = _spy()      # m^2, nominal piston area A side
SPY_AREA_B = _spy()      # m^2, nominal annulus area B side
SPY_VOL_A0 = _spy()      # m^3, nominal dead volume A
SPY_VOL_B0 = _spy()      # m^3, nominal dead volume B
SPY_X_ERROR = _spy()     # m, error of a measured travel (one quantum + 4 noise sigmas)
NSP_CYL = _spy.size

# the parameter vector
_sp = Slots("SP_")
SP_DT = _sp()            # s, control period
SP_P_LO = _sp()          # Pa, lowest plausible reading
SP_P_HI = _sp()          # Pa, highest plausible reading
SP_P_VENT_MIN = _sp()    # Pa, the vented-rising check needs a reading above this
SP_U_HARD = _sp()        # 1
SP_U_FED = _sp()         # 1
SP_WINDOW = _sp()        # samples
SP_DROP = _sp()          # Pa
SP_RANGE_N = _sp()       # samples
SP_FREEZE_N = _sp()      # samples
SP_FREEZE_FLOOR = _sp()  # Pa, the least model change that names a frozen reading
SP_FREEZE_TOL = _sp()    # 1, FREEZE_MODEL_TOLERANCE
SP_JITTER_A = _sp()      # 1, pole of the jitter's running mean
SP_SPOOL_A = _sp(_N_CH)  # 1, pole of each valve's spool lag, valve order
SP_N_POLY = _sp()        # 1, polytropic exponent n
SP_RT = _sp()            # J/kg, R T_S
SP_TRACK_LIMIT = _sp()   # m
SP_TRACK_N = _sp()       # samples
SP_STROKE_MARGIN = _sp()  # m
SP_KIN = _sp(N_KN)       # the nominal mechanism (KN_* of rig._kinematics_kernels)
SP_CYL = _sp(NSP_CYL * _N_CY)   # cylinder i at SP_CYL + NSP_CYL i (SPY_*)
NSPARAM = _sp.size

# ------------------------------------------------------------------ state
# per chamber
_spc = Slots("SPC_")
SPC_LAST = _spc()        # Pa, previous reading
SPC_LAST2 = _spc()       # Pa, the reading before that
SPC_JITTER = _spc()      # Pa, running mean of |second difference| of the reading
SPC_FREEZE = _spc()      # samples the reading has not changed while driven (noisy test)
SPC_RUN = _spc()         # samples the reading has not changed (model test)
SPC_FLOW_SUM = _spc()    # Pa, the flow part of the model's change over that run
SPC_VOL_SUM = _spc()     # Pa, the volume part of the model's change over that run
SPC_LEAK_SUM = _spc()    # Pa, |the flow part with the valve closed| over that run
SPC_U_PREV = _spc()      # 1, the command applied since the last sample
SPC_SPOOL = _spc()       # 1, the spool position of the first-order stand-in
SPC_FEED = _spc()        # samples the valve has been fed hard (u >= U_HARD)
SPC_VENT = _spc()        # samples the valve has been vented hard (u <= -U_HARD)
SPC_RANGE = _spc()       # samples the reading has been out of range
NCH = _spc.size

# per cylinder
_scy = Slots("SCY_")
SCY_X1 = _scy()          # m, measured position one sample ago
SCY_X2 = _scy()          # m, two samples ago
SCY_TRACK = _scy()       # samples the tracking error has been beyond the limit
SCY_DX = _scy()          # m, x_k - x_{k-1} of the measured position
NCY = _scy.size

# ring buffer row: the six chamber readings of one sample
_sr = Slots("SR_")
SR_PRESSURE = _sr(_N_CH)  # Pa, valve order
NSR = _sr.size

# the state vector
_s = Slots("S_")
S_TRIPPED = _s()         # 1.0 once tripped (latched)
S_CODE = _s()            # CODE_*
S_CHANNEL = _s()         # chamber 0..5 or cylinder 0..2 of the failed check (-1: none)
S_T_TRIP = _s()          # s, time of the trip
S_VALUE = _s()           # the offending value (Pa or m)
S_LIMIT = _s()           # the limit it crossed (Pa or m)
S_K = _s()               # samples seen since the reset
S_HEAD = _s()            # ring index of sample k
S_CH0 = _s(NCH * _N_CH)  # chamber j at S_CH0 + NCH j (SPC_*)
S_CY0 = _s(NCY * _N_CY)  # cylinder i at S_CY0 + NCY i (SCY_*)
S_RING = _s(NSR * _RING)  # ring row m at S_RING + NSR m (SR_*)
NSSTATE = _s.size


def pack_supervisor_params(nominal: RigParams, dt_s: float) -> np.ndarray:
    """The supervisor's parameter vector from the NOMINAL rig and the control period (s)."""
    pn = nominal.pneumatics
    # NaN until written: a slot the packer forgot shows up in the tests.
    p = np.full(NSPARAM, np.nan)
    p_s, p_0 = pn.supply_pressure_pa, pn.ambient_pressure_pa
    p[SP_DT] = dt_s
    p[SP_P_LO] = p_0 - RANGE_MARGIN_PA
    p[SP_P_HI] = 1.1 * p_s + RANGE_MARGIN_PA
    p[SP_P_VENT_MIN] = p_0 + RANGE_MARGIN_PA
    p[SP_U_HARD] = U_HARD
    p[SP_U_FED] = U_FED
    p[SP_WINDOW] = WINDOW_SAMPLES
    p[SP_DROP] = DROP_PA
    p[SP_RANGE_N] = RANGE_SAMPLES
    p[SP_FREEZE_N] = FREEZE_SAMPLES
    p[SP_FREEZE_FLOOR] = max(FREEZE_FLOOR_QUANTA * nominal.sensors.pressure_resolution_pa,
                             FREEZE_FLOOR_PA)
    p[SP_FREEZE_TOL] = FREEZE_MODEL_TOLERANCE
    p[SP_JITTER_A] = math.exp(-1.0 / FREEZE_JITTER_SAMPLES)
    for j, valve in enumerate(nominal.valves):
        p[SP_SPOOL_A + j] = math.exp(-dt_s / valve.spool_lag_s)
    p[SP_N_POLY] = pn.polytropic_exponent
    p[SP_RT] = pn.gas_constant_j_kg_k * pn.supply_temperature_k
    p[SP_TRACK_LIMIT] = TRACK_LIMIT_M
    p[SP_TRACK_N] = TRACK_SAMPLES
    p[SP_STROKE_MARGIN] = STROKE_MARGIN_M
    geo = nominal.geometry
    quantum = 2.0 * math.pi / nominal.sensors.encoder_counts_per_rev
    pack_kinematics(geo, p, SP_KIN)
    for i, cyl in enumerate(nominal.cylinders):
        f_max = cyl.area_a_m2 * (1.1 * p_s - p_0) + 10.0
        a_max = f_max / (0.5 * cyl.reduced_mass_kg)
        if i < 2:
            a, r = geo.base_distance_m[i], geo.lever_arm_m[i]
            q_x = quantum * a * r / abs(a - r)   # |ds/dtheta| <= a r / |a - r|
            noise = 0.0
        else:
            q_x = nominal.sensors.position_resolution_m
            noise = nominal.sensors.position_noise_m
        o = SP_CYL + NSP_CYL * i
        p[o + SPY_STROKE] = cyl.stroke_m
        p[o + SPY_JUMP] = a_max * dt_s * dt_s + 4.0 * q_x + 12.0 * noise
        p[o + SPY_AREA_A] = cyl.area_a_m2
        p[o + SPY_AREA_B] = cyl.area_b_m2
        p[o + SPY_VOL_A0] = cyl.dead_volume_a_m3
        p[o + SPY_VOL_B0] = cyl.dead_volume_b_m3
        p[o + SPY_X_ERROR] = q_x + 4.0 * noise
    return p


def new_supervisor_state() -> np.ndarray:
    """A state vector (call :func:`supervisor_reset` before the first step)."""
    return np.zeros(NSSTATE)


@nb.njit(cache=True)
def _position(params: np.ndarray, sensors: np.ndarray, i: int) -> float:
    # T1^-1 of the nominal slider-crank for cylinders 1, 2; the position sensor for 3.
    if i == 2:
        return sensors[SENSOR_X3]
    return crank_position(params, SP_KIN + KN_CRANK + N_CR * i, sensors[i])


@nb.njit(cache=True)
def supervisor_reset(state: np.ndarray, params: np.ndarray, sensors: np.ndarray) -> None:
    """Clear the latch and fill the histories with the readings ``sensors`` (at rest)."""
    state[:] = 0.0
    state[S_CHANNEL] = -1.0
    for j in range(_N_CH):
        p = sensors[SENSOR_PRESSURE0 + j]
        state[S_CH0 + NCH * j + SPC_LAST] = p
        state[S_CH0 + NCH * j + SPC_LAST2] = p
        for m in range(_RING):
            state[S_RING + NSR * m + SR_PRESSURE + j] = p
    for i in range(_N_CY):
        x = _position(params, sensors, i)
        state[S_CY0 + NCY * i + SCY_X1] = x
        state[S_CY0 + NCY * i + SCY_X2] = x


@nb.njit(cache=True)
def _trip(state: np.ndarray, code: int, channel: int, t: float, value: float,
          limit: float) -> None:
    state[S_TRIPPED] = 1.0
    state[S_CODE] = code
    state[S_CHANNEL] = channel
    state[S_T_TRIP] = t
    state[S_VALUE] = value
    state[S_LIMIT] = limit


def latch_operator_stop(state: np.ndarray, t: float) -> None:
    """Latch an operator's e-stop at time ``t`` (s): the same safe state as a trip.

    Not a detected fault: :func:`describe_trip` names it ``"operator-stop"`` (code
    :data:`CODE_OPERATOR`). Has no effect on a state that has already tripped.
    """
    if state[S_TRIPPED] == 0.0:
        _trip(state, CODE_OPERATOR, -1, t, 0.0, 0.0)


@nb.njit(cache=True)
def _record(state: np.ndarray, params: np.ndarray, sensors: np.ndarray, u: np.ndarray,
            head: int) -> None:
    # The readings into ring row ``head``; the hard-feed and hard-vent run counters.
    row = S_RING + NSR * head
    u_hard = params[SP_U_HARD]
    for j in range(_N_CH):
        c = S_CH0 + NCH * j
        state[row + SR_PRESSURE + j] = sensors[SENSOR_PRESSURE0 + j]
        state[c + SPC_FEED] = state[c + SPC_FEED] + 1.0 if u[j] >= u_hard else 0.0
        state[c + SPC_VENT] = state[c + SPC_VENT] + 1.0 if u[j] <= -u_hard else 0.0


@nb.njit(cache=True)
def _check_range(state: np.ndarray, params: np.ndarray, t: float,
                 sensors: np.ndarray) -> None:
    # 1. a reading out of range (or not finite), persistent for SP_RANGE_N samples
    for j in range(_N_CH):
        c = S_CH0 + NCH * j
        p = sensors[SENSOR_PRESSURE0 + j]
        if p < params[SP_P_LO] or p > params[SP_P_HI] or not math.isfinite(p):
            state[c + SPC_RANGE] += 1.0
            if state[c + SPC_RANGE] >= params[SP_RANGE_N]:
                _trip(state, CODE_RANGE, j, t, p,
                      params[SP_P_LO] if p < params[SP_P_LO] else params[SP_P_HI])
        else:
            state[c + SPC_RANGE] = 0.0


@nb.njit(cache=True)
def _check_positions(state: np.ndarray, params: np.ndarray, t: float, sensors: np.ndarray,
                     x_d: np.ndarray, k: int) -> None:
    # 2. jumps, 7. stroke and 8. tracking error of the measured positions
    margin = params[SP_STROKE_MARGIN]
    for i in range(_N_CY):
        y = S_CY0 + NCY * i
        x = _position(params, sensors, i)
        o = SP_CYL + NSP_CYL * i
        d2 = x - 2.0 * state[y + SCY_X1] + state[y + SCY_X2]
        if state[S_TRIPPED] == 0.0 and k >= 2 and abs(d2) > params[o + SPY_JUMP]:
            _trip(state, CODE_JUMP, i, t, d2, params[o + SPY_JUMP])
        if state[S_TRIPPED] == 0.0 and (x < -margin or x > params[o + SPY_STROKE] + margin):
            _trip(state, CODE_STROKE, i, t, x, params[o + SPY_STROKE])
        state[y + SCY_DX] = x - state[y + SCY_X1]
        state[y + SCY_X2] = state[y + SCY_X1]
        state[y + SCY_X1] = x
        if abs(x_d[i] - x) > params[SP_TRACK_LIMIT]:
            state[y + SCY_TRACK] += 1.0
            if state[S_TRIPPED] == 0.0 and state[y + SCY_TRACK] >= params[SP_TRACK_N]:
                _trip(state, CODE_TRACKING, i, t, x_d[i] - x, params[SP_TRACK_LIMIT])
        else:
            state[y + SCY_TRACK] = 0.0


@nb.njit(cache=True)
def _check_supply(state: np.ndarray, params: np.ndarray, t: float, sensors: np.ndarray,
                  u: np.ndarray, row_old: int) -> None:
    # 3. supply loss: one chamber fed hard and falling, and a second fed one falling too
    window = int(params[SP_WINDOW])
    n_fall = 0
    hard_fall = False
    worst = 0.0
    for j in range(_N_CH):
        change = sensors[SENSOR_PRESSURE0 + j] - state[row_old + SR_PRESSURE + j]
        if u[j] >= params[SP_U_FED] and change < -0.5 * params[SP_DROP]:
            n_fall += 1
            worst = min(worst, change)
            if state[S_CH0 + NCH * j + SPC_FEED] > window and change < -params[SP_DROP]:
                hard_fall = True
    if hard_fall and n_fall >= 2:
        _trip(state, CODE_SUPPLY, -1, t, worst, -params[SP_DROP])


@nb.njit(cache=True)
def _model_change(state: np.ndarray, params: np.ndarray, table: np.ndarray, j: int,
                  p: float) -> tuple[float, float, float, float]:
    # The chamber model over the last sample (module docstring, check 6), Pa: its flow
    # part T (n/V) R T_S f(s, p), its volume part (n/V) p dV, the flow part with the valve
    # closed, and the volume part of one travel error (n/V) p A q_x.
    i = j // 2
    o = SP_CYL + NSP_CYL * i
    y = S_CY0 + NCY * i
    x = state[y + SCY_X1]
    if j % 2 == 0:
        area = params[o + SPY_AREA_A]
        dead = params[o + SPY_VOL_A0]
        volume = dead + area * x
        d_volume = area * state[y + SCY_DX]
    else:
        area = params[o + SPY_AREA_B]
        dead = params[o + SPY_VOL_B0]
        volume = dead + area * (params[o + SPY_STROKE] - x)
        d_volume = -area * state[y + SCY_DX]
    # a reading outside the stroke is check 7's; the model needs a positive volume
    scale = params[SP_N_POLY] / max(volume, 0.1 * dead)
    to_pa = params[SP_DT] * scale * params[SP_RT]
    mdot = valve_flow(table, j, state[S_CH0 + NCH * j + SPC_SPOOL], p)
    return (to_pa * mdot, scale * p * d_volume, to_pa * valve_flow(table, j, 0.0, p),
            scale * p * area * params[o + SPY_X_ERROR])


@nb.njit(cache=True)
def _check_frozen(state: np.ndarray, params: np.ndarray, table: np.ndarray, t: float,
                  j: int, p: float, u_j: float) -> None:
    # 6. the two tests of a frozen reading (module docstring)
    c = S_CH0 + NCH * j
    a = params[SP_SPOOL_A + j]
    state[c + SPC_SPOOL] = a * state[c + SPC_SPOOL] + (1.0 - a) * state[c + SPC_U_PREV]
    a = params[SP_JITTER_A]
    jitter = abs(p - 2.0 * state[c + SPC_LAST] + state[c + SPC_LAST2])
    state[c + SPC_JITTER] = a * state[c + SPC_JITTER] + (1.0 - a) * jitter
    if p != state[c + SPC_LAST]:
        state[c + SPC_FREEZE] = 0.0
        state[c + SPC_RUN] = 0.0
        state[c + SPC_FLOW_SUM] = 0.0
        state[c + SPC_VOL_SUM] = 0.0
        state[c + SPC_LEAK_SUM] = 0.0
        return
    n_min = params[SP_FREEZE_N]
    floor = params[SP_FREEZE_FLOOR]
    if abs(u_j) >= params[SP_U_FED]:
        state[c + SPC_FREEZE] += 1.0
        if state[c + SPC_FREEZE] >= n_min and state[c + SPC_JITTER] > floor:
            _trip(state, CODE_FROZEN, j, t, p, math.nan)
            return
    flow, vol, leak, travel = _model_change(state, params, table, j, p)
    state[c + SPC_RUN] += 1.0
    state[c + SPC_FLOW_SUM] += flow
    state[c + SPC_VOL_SUM] += vol
    state[c + SPC_LEAK_SUM] += abs(leak)
    expected = state[c + SPC_FLOW_SUM] - state[c + SPC_VOL_SUM]
    band = (floor + params[SP_FREEZE_TOL] * (abs(state[c + SPC_FLOW_SUM])
                                             + abs(state[c + SPC_VOL_SUM]))
            + state[c + SPC_LEAK_SUM] + travel)
    if state[c + SPC_RUN] >= n_min and abs(expected) > band:
        _trip(state, CODE_FROZEN, j, t, p, expected)


@nb.njit(cache=True)
def _check_chambers(state: np.ndarray, params: np.ndarray, table: np.ndarray, t: float,
                    sensors: np.ndarray, u: np.ndarray, row_old: int, warm: bool) -> None:
    # 4.-6. each chamber against its command: fed but falling, vented but rising, frozen
    window = int(params[SP_WINDOW])
    for j in range(_N_CH):
        if state[S_TRIPPED] != 0.0:
            break
        c = S_CH0 + NCH * j
        p = sensors[SENSOR_PRESSURE0 + j]
        change = p - state[row_old + SR_PRESSURE + j]
        if warm and state[c + SPC_FEED] > window and change < -params[SP_DROP]:
            _trip(state, CODE_FED_FALLING, j, t, change, -params[SP_DROP])
        elif (warm and state[c + SPC_VENT] > window and change > params[SP_DROP]
              and p > params[SP_P_VENT_MIN]):
            _trip(state, CODE_VENT_RISING, j, t, change, params[SP_DROP])
        else:
            _check_frozen(state, params, table, t, j, p, u[j])
        state[c + SPC_LAST2] = state[c + SPC_LAST]
        state[c + SPC_LAST] = p
        state[c + SPC_U_PREV] = u[j]


@nb.njit(cache=True)
def supervisor_step(state: np.ndarray, params: np.ndarray, table: np.ndarray, t: float,
                    sensors: np.ndarray, x_d: np.ndarray, u: np.ndarray) -> bool:
    """One supervision sample; the safe state written into ``u`` once tripped.

    Parameters
    ----------
    state : supervisor state (``S_*``), advanced in place
    params : :func:`pack_supervisor_params`
    table : the packed valve map the controller uses (its model of the valves' flow)
    t : float, s, time of the sample
    sensors : (9,) readings of this sample (port layout)
    x_d : (3,) m, desired cylinder positions sent to the controller at this sample
    u : (6,) valve commands of the controller; set to 0 (closed) when tripped

    Returns
    -------
    bool
        True when the supervisor is (now or earlier) tripped.
    """
    if state[S_TRIPPED] != 0.0:
        u[:] = 0.0
        return True
    k = int(state[S_K])
    window = int(params[SP_WINDOW])
    head = (int(state[S_HEAD]) + 1) % _RING
    row_old = S_RING + NSR * ((head - window) % _RING)
    _record(state, params, sensors, u, head)
    state[S_HEAD] = head
    state[S_K] = k + 1
    warm = k >= window
    _check_range(state, params, t, sensors)
    _check_positions(state, params, t, sensors, x_d, k)
    if state[S_TRIPPED] == 0.0 and warm:
        _check_supply(state, params, t, sensors, u, row_old)
    _check_chambers(state, params, table, t, sensors, u, row_old, warm)
    if state[S_TRIPPED] != 0.0:
        u[:] = 0.0
        return True
    return False


#: Per fault code: what the channel index names (``chamber``, ``cylinder`` or a fixed
#: name) and the sentence of :func:`describe_trip`, a :meth:`str.format` template over the
#: channel ``c``, the reading ``v`` and the limit ``lim`` in the user's units (``_kpa``,
#: ``_mm``; the frozen-sensor limit is the model's change, Pa) and the supervisor's
#: constants.
_TRIP_TEXTS: dict[int, tuple[str, str]] = {
    CODE_RANGE: ("chamber", "pressure sensor {c} reads {v_kpa:.1f} kPa abs, {side} the "
                 "plausible limit {lim_kpa:.1f} kPa"),
    CODE_JUMP: ("cylinder", "{c} position jumped by {jump_mm:.3f} mm in one sample "
                "(second difference), more than the physical limit {lim_mm:.3f} mm: lost "
                "encoder counts or a position-sensor fault"),
    CODE_SUPPLY: ("supply", "several chambers lost pressure while fed (up to {drop_kpa:.1f} "
                  "kPa in {window} samples): supply pressure lost"),
    CODE_FED_FALLING: ("chamber", "chamber {c} fed at u >= {u_hard:g} for {window} samples "
                       "but its pressure fell by {drop_kpa:.1f} kPa"),
    CODE_VENT_RISING: ("chamber", "chamber {c} vented at u <= -{u_hard:g} for {window} "
                       "samples but its pressure rose by {v_kpa:.1f} kPa: valve stuck open "
                       "to supply"),
    CODE_FROZEN: ("chamber", "pressure sensor {c} stuck at {v_kpa:.2f} kPa for {freeze} "
                  "samples or more while its valve and the piston motion should have "
                  "changed it by {lim_kpa:+.2f} kPa"),
    CODE_STROKE: ("cylinder", "{c} measured at {v_mm:.2f} mm, outside its stroke "
                  "[0, {lim_mm:g}] mm"),
    CODE_TRACKING: ("cylinder", "{c} tracking error {v_mm:+.2f} mm beyond {lim_mm:g} mm "
                    "for {track} samples"),
    CODE_OPERATOR: ("operator", "stop requested by the operator (not a detected fault)"),
}
#: The frozen sensor named by its lost jitter (its limit is NaN: no model change).
_FROZEN_NOISY_TEXT = ("pressure sensor {c} stuck at {v_kpa:.2f} kPa for {freeze} samples "
                      "while its valve was driven; the reading was noisy before, a live "
                      "one changes almost every sample")


def describe_trip(state: np.ndarray) -> dict[str, object] | None:
    """The latched trip as ``{"name", "code", "t_s", "channel", "detail"}`` (None if none).

    ``detail`` is one sentence with the reading and the limit in the user's units, from
    the code's template in :data:`_TRIP_TEXTS`.
    """
    if state[S_TRIPPED] == 0.0:
        return None
    code = int(state[S_CODE])
    ch = int(state[S_CHANNEL])
    t = float(state[S_T_TRIP])
    v, lim = float(state[S_VALUE]), float(state[S_LIMIT])
    kind, template = _TRIP_TEXTS.get(code, _TRIP_TEXTS[CODE_TRACKING])
    if code == CODE_FROZEN and math.isnan(lim):
        template = _FROZEN_NOISY_TEXT
    if kind == "chamber":
        channel = VALVE_NAMES[ch]
    elif kind == "cylinder":
        channel = f"cylinder {ch + 1}"
    else:
        channel = kind
    detail = template.format(
        c=channel, v_kpa=v / 1e3, lim_kpa=lim / 1e3, drop_kpa=-v / 1e3, v_mm=v * 1e3,
        jump_mm=abs(v) * 1e3, lim=lim, lim_mm=lim * 1e3,
        side="below" if v < lim else "above", window=WINDOW_SAMPLES, u_hard=U_HARD,
        track=TRACK_SAMPLES, freeze=FREEZE_SAMPLES)
    return {"name": FAULT_CODES[code], "code": code, "t_s": round(t, 6), "channel": channel,
            "detail": detail}


guard_kernel_cache(__name__, _kernels, _kinematics_kernels, ports)
