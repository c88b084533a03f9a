r"""The cascaded flatness-based controller of the three cylinders (DESIGN, "The controller").

Per cylinder ``i`` and control sample ``k`` (rate ``1/T``, default 1 kHz):

1. measured position ``y`` (``T1^-1`` of the encoder angle for cylinders 1 and 2, the
   position sensor for cylinder 3) and the force from the measured pressures
   ``dF = A_A p_A - A_B p_B - p_0 (A_A - A_B)``;
2. observer of ``(x, v, F_U)`` (:mod:`tumourmimic.control.observer`);
3. every ``D``-th sample (outer rate, default 500 Hz): anti-windup integral, the flat
   position law ``dF_d, dF_d'`` (:mod:`tumourmimic.control.position_loop`) and the force
   allocation ``p_A,d, p_B,d, p_A,d', p_B,d'``
   (:mod:`tumourmimic.control.force_allocation`);
4. between outer samples the desired pressures move on along their rates (first-order
   hold, kept inside the pressure bounds);
5. per chamber the inverse pressure dynamics, the inverse valve map and the spool-lag
   compensation (:mod:`tumourmimic.control.pressure_loop`), giving ``u`` in [-1, 1].

Everything runs in one numba kernel :func:`cascaded_step` over float64 arrays; the class
:class:`CascadedController` builds the arrays from the nominal rig, the identified valve
map and the settings, and wraps the kernel for Python callers. A compiled closed loop
calls ``controller.kernel(state, param_vector, table, sensors, ref, u_out, diag)``
directly (and ``controller.reset_kernel(state, param_vector, table, sensors)`` first).

Array layouts (named once here):

- ``param_vector``: globals ``P_*``, the geometry vector at ``GEO0``, per cylinder a block of
  ``NCYL_PAR`` at ``CYL0 + NCYL_PAR i`` (offsets ``C_*``), per valve a block of
  ``NVALVE_PAR`` at ``VALVE0 + NVALVE_PAR k`` (offsets ``V_*``);
- ``state``: globals ``S_*``, per cylinder a block of ``NCYL_STATE`` at
  ``SC0 + NCYL_STATE i`` (offsets ``X_HAT`` ...);
- ``diag`` (shape (``N_DIAG``,)): ``D_F_U`` (3, N, estimated disturbance ``F_U``),
  ``D_P_D`` (6, Pa, desired pressures in valve order), ``D_FORCE_D`` (3, N), ``D_X_HAT``
  (3, m), ``D_V_HAT`` (3, m/s), ``D_SAT`` (3, force allocation saturation flags).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from tumourmimic.control.force_allocation import allocate
from tumourmimic.control.observer import observer_gain, observer_update
from tumourmimic.control.parameters import ControllerParams, load_controller_params
from tumourmimic.control.position_loop import (
    friction_feedforward,
    integrate_error,
    position_gains,
    position_law,
)
from tumourmimic.control.pressure_loop import flow_demand, pressure_loop_gains, spool_command
from tumourmimic.control.valve_map import ValveMap, valve_inverse
from tumourmimic.errors import ControllerParameterError
from tumourmimic.rig._kinematics_kernels import crank_position
from tumourmimic.rig.kinematics import N_GEOMETRY, geometry_vector
from tumourmimic.rig.params import N_CYLINDERS, N_VALVES, RigParams
from tumourmimic.rig.ports import N_SENSORS, N_VALVE_INPUTS, SENSOR_PRESSURE0, SENSOR_X3

# ------------------------------------------------------------------ parameter vector
(
    P_DT,            # s, control sample time T
    P_DT_OUTER,      # s, outer sample time D T
    P_DIVIDER,       # 1, D (control samples per outer sample)
    P_P_AMB,         # Pa, p_0
    P_N_POLY,        # 1, polytropic exponent n
    P_RT,            # J/kg, R T
    P_P_LO,          # Pa, lower bound of desired pressures
    P_P_HI,          # Pa, upper bound
    P_FORCE_FILTER,  # 1, first-order filter coefficient of the measured force (1: off)
    P_FRIC_VEL,      # m/s, velocity scale of the friction feed-forward tanh(x_d' / v_f)
) = range(10)
GEO0 = 10
NGLOBAL_PAR = GEO0 + N_GEOMETRY
(
    C_MASS,          # kg, nominal reduced mass
    C_INV_MASS,      # 1/kg
    C_AREA_A,        # m^2
    C_AREA_B,        # m^2
    C_VA0,           # m^3, nominal dead volume A
    C_VB0,           # m^3, nominal dead volume B
    C_STROKE,        # m
    C_AMB_FORCE,     # N, p_0 (A_A - A_B)
    C_K0,            # 1/s^2
    C_K1,            # 1/s
    C_KI,            # 1/s^3
    C_INT_LIMIT,     # m s, clamp of the error integral
    C_LEVEL_SUM,     # N, S = A_A p_A + A_B p_B of the level condition
    C_LX,            # 1, observer gains
    C_LV,            # 1/s
    C_LF,            # N/m
    C_FRIC_FF,       # N, amplitude of the friction feed-forward
) = range(17)
NCYL_PAR = 17
CYL0 = NGLOBAL_PAR
(
    V_SPOOL_A,       # 1, exp(-T / tau_spool), nominal spool model
    V_SPOOL_GAIN,    # 1, spool gain g of the pressure loop
    V_KP,            # 1/s, pressure gain k_p of the pressure loop
) = range(3)
NVALVE_PAR = 3
VALVE0 = CYL0 + NCYL_PAR * N_CYLINDERS
NPARAM = VALVE0 + NVALVE_PAR * N_VALVES

# ------------------------------------------------------------------ state vector
S_COUNT = 0          # control samples since the last outer sample
SC0 = 1
(
    X_HAT,           # m
    V_HAT,           # m/s
    F_HAT,           # N, estimated lumped disturbance F_U
    INTEGRAL,        # m s, integral of (x_hat - x_d)
    FORCE_D,         # N
    PA_D,            # Pa, desired pressures at the last outer sample
    PB_D,
    DPA_D,           # Pa/s, their rates
    DPB_D,
    SAT,             # force allocation saturation flag of the last outer sample
    FORCE_PREV,      # N, (filtered) measured force of the previous sample
    SPOOL_A_HAT,     # 1, spool model of valve A
    SPOOL_B_HAT,     # 1, spool model of valve B
    F_FF,            # N, friction feed-forward of the last outer sample
) = range(14)
NCYL_STATE = 14
NSTATE = SC0 + NCYL_STATE * N_CYLINDERS

# ------------------------------------------------------------------ diagnostics
D_F_U = 0
D_P_D = 3
D_FORCE_D = 9
D_X_HAT = 12
D_V_HAT = 15
D_SAT = 18
N_DIAG = 21


@nb.njit(cache=True)
def measured_positions(params: np.ndarray, sensors: np.ndarray, out: np.ndarray) -> None:
    """Cylinder positions from the sensor vector (``T1^-1`` of the encoder angles), m."""
    geo = params[GEO0:GEO0 + N_GEOMETRY]
    out[0] = crank_position(geo, 0, sensors[0])
    out[1] = crank_position(geo, 1, sensors[1])
    out[2] = sensors[SENSOR_X3]


@nb.njit(cache=True)
def _measured_force(params: np.ndarray, o: int, p_a: float, p_b: float) -> float:
    return params[o + C_AREA_A] * p_a - params[o + C_AREA_B] * p_b - params[o + C_AMB_FORCE]


@nb.njit(cache=True)
def cascaded_reset(state: np.ndarray, params: np.ndarray, table: np.ndarray,
                   sensors: np.ndarray) -> None:
    """Start the controller at rest at the measured state.

    ``x_hat`` = measured position, ``v_hat = 0``, ``F_U_hat`` = measured force (a piston at
    rest carries its disturbance), zero integral, desired pressures = measured ones.
    ``table`` is unused (same signature as the PID's reset).
    """
    x = np.empty(3)
    measured_positions(params, sensors, x)
    state[S_COUNT] = 0.0
    for i in range(N_CYLINDERS):
        o = CYL0 + NCYL_PAR * i
        s = SC0 + NCYL_STATE * i
        p_a = sensors[SENSOR_PRESSURE0 + 2 * i]
        p_b = sensors[SENSOR_PRESSURE0 + 2 * i + 1]
        force = _measured_force(params, o, p_a, p_b)
        state[s + X_HAT] = x[i]
        state[s + V_HAT] = 0.0
        state[s + F_HAT] = force
        state[s + INTEGRAL] = 0.0
        state[s + FORCE_D] = force
        state[s + PA_D] = p_a
        state[s + PB_D] = p_b
        state[s + DPA_D] = 0.0
        state[s + DPB_D] = 0.0
        state[s + SAT] = 0.0
        state[s + FORCE_PREV] = force
        state[s + SPOOL_A_HAT] = 0.0
        state[s + SPOOL_B_HAT] = 0.0
        state[s + F_FF] = 0.0


@nb.njit(cache=True)
def _chamber(params: np.ndarray, table: np.ndarray, state: np.ndarray, k: int, s_hat: int,
             p_d: float, dp_d: float, p: float, volume: float, volume_rate: float) -> float:
    v = VALVE0 + NVALVE_PAR * k
    mdot = flow_demand(p_d, dp_d, p, volume, volume_rate, params[v + V_KP], params[P_N_POLY],
                       params[P_RT])
    s_d = valve_inverse(table, k, mdot, p)
    u = spool_command(s_d, state[s_hat], params[v + V_SPOOL_GAIN])
    a = params[v + V_SPOOL_A]
    state[s_hat] = a * state[s_hat] + (1.0 - a) * u
    return u


@nb.njit(cache=True)
def cascaded_step(state: np.ndarray, params: np.ndarray, table: np.ndarray,
                  sensors: np.ndarray, ref: np.ndarray, u_out: np.ndarray,
                  diag: np.ndarray) -> None:
    """One control sample of the cascaded controller (module docstring), in place.

    Parameters
    ----------
    state : ndarray, shape (NSTATE,)
    params : ndarray, shape (NPARAM,)
    table : ndarray, packed valve map (:meth:`ValveMap.packed`)
    sensors : ndarray, shape (9,), port layout of :mod:`tumourmimic.rig.ports`
    ref : ndarray, shape (4, 3), reference flag of the cylinders (m, m/s, m/s^2, m/s^3)
    u_out : ndarray, shape (6,), receives the valve inputs
    diag : ndarray, shape (N_DIAG,), receives the diagnostics
    """
    dt = params[P_DT]
    count = state[S_COUNT]
    outer = count == 0.0
    t_hold = count * dt
    p_lo = params[P_P_LO]
    p_hi = params[P_P_HI]
    c_f = params[P_FORCE_FILTER]
    geo = params[GEO0:GEO0 + N_GEOMETRY]
    for i in range(N_CYLINDERS):
        o = CYL0 + NCYL_PAR * i
        s = SC0 + NCYL_STATE * i
        if i == 2:
            y = sensors[SENSOR_X3]
        else:
            y = crank_position(geo, i, sensors[i])
        p_a = sensors[SENSOR_PRESSURE0 + 2 * i]
        p_b = sensors[SENSOR_PRESSURE0 + 2 * i + 1]
        # The observer sees the force minus the known friction feed-forward, so that F_HAT
        # is the residual disturbance (the whole F_U when the feed-forward is off).
        observer_update(state, s + X_HAT, y, state[s + FORCE_PREV] - state[s + F_FF], dt,
                        params[o + C_INV_MASS], params[o + C_LX], params[o + C_LV],
                        params[o + C_LF])
        force = _measured_force(params, o, p_a, p_b)
        state[s + FORCE_PREV] += c_f * (force - state[s + FORCE_PREV])
        x_hat = state[s + X_HAT]
        v_hat = state[s + V_HAT]
        if outer:
            integral = integrate_error(state[s + INTEGRAL], x_hat - ref[0, i],
                                       params[P_DT_OUTER], int(state[s + SAT]),
                                       params[o + C_INT_LIMIT])
            state[s + INTEGRAL] = integral
            f_d, df_d = position_law(x_hat, v_hat, state[s + F_HAT], ref, i, integral,
                                     params[o + C_MASS], params[o + C_K0], params[o + C_K1],
                                     params[o + C_KI])
            f_ff, df_ff = friction_feedforward(ref[1, i], ref[2, i], params[o + C_FRIC_FF],
                                               params[P_FRIC_VEL])
            state[s + F_FF] = f_ff
            f_d += f_ff
            df_d += df_ff
            pa0, pb0, dpa, dpb, sat = allocate(
                f_d, df_d, params[o + C_AREA_A], params[o + C_AREA_B], params[P_P_AMB],
                params[o + C_LEVEL_SUM], p_lo, p_hi)
            state[s + FORCE_D] = f_d
            state[s + PA_D] = pa0
            state[s + PB_D] = pb0
            state[s + DPA_D] = dpa
            state[s + DPB_D] = dpb
            state[s + SAT] = sat
        pa_d = min(p_hi, max(p_lo, state[s + PA_D] + t_hold * state[s + DPA_D]))
        pb_d = min(p_hi, max(p_lo, state[s + PB_D] + t_hold * state[s + DPB_D]))
        stroke = params[o + C_STROKE]
        x_v = min(stroke, max(0.0, x_hat))
        area_a = params[o + C_AREA_A]
        area_b = params[o + C_AREA_B]
        u_out[2 * i] = _chamber(params, table, state, 2 * i, s + SPOOL_A_HAT, pa_d,
                                state[s + DPA_D], p_a, params[o + C_VA0] + area_a * x_v,
                                area_a * v_hat)
        u_out[2 * i + 1] = _chamber(params, table, state, 2 * i + 1, s + SPOOL_B_HAT, pb_d,
                                    state[s + DPB_D], p_b,
                                    params[o + C_VB0] + area_b * (stroke - x_v),
                                    -area_b * v_hat)
        diag[D_F_U + i] = state[s + F_HAT] + state[s + F_FF]
        diag[D_P_D + 2 * i] = pa_d
        diag[D_P_D + 2 * i + 1] = pb_d
        diag[D_FORCE_D + i] = state[s + FORCE_D]
        diag[D_X_HAT + i] = x_hat
        diag[D_V_HAT + i] = v_hat
        diag[D_SAT + i] = state[s + SAT]
    count += 1.0
    state[S_COUNT] = 0.0 if count >= params[P_DIVIDER] else count


def pack_cascaded_params(nominal: RigParams, settings: ControllerParams) -> np.ndarray:
    """The kernel's parameter vector from the nominal rig and the settings.

    Gains: :func:`~tumourmimic.control.position_loop.position_gains` (outer bandwidth,
    damping, integral ratio), :func:`~tumourmimic.control.observer.observer_gain` (observer
    bandwidth, at the control rate),
    :func:`~tumourmimic.control.pressure_loop.pressure_loop_gains` (pressure time constant,
    spool pole, nominal spool time constant).
    """
    c = settings.cascaded
    r = settings.rates
    pn = nominal.pneumatics
    p = np.zeros(NPARAM)
    dt = r.dt_s
    p[P_DT] = dt
    p[P_DT_OUTER] = dt * r.outer_divider
    p[P_DIVIDER] = r.outer_divider
    p[P_P_AMB] = pn.ambient_pressure_pa
    p[P_N_POLY] = pn.polytropic_exponent
    p[P_RT] = pn.gas_constant_j_kg_k * pn.supply_temperature_k
    p[P_P_LO] = pn.ambient_pressure_pa + c.pressure_margin_pa
    p[P_P_HI] = pn.supply_pressure_pa - c.pressure_margin_pa
    if p[P_P_HI] <= p[P_P_LO]:
        raise ControllerParameterError(
            f"pressure margin {c.pressure_margin_pa / 1e3:g} kPa leaves no pressure range "
            f"between ambient and supply",
            source=f"{settings.source}: cascaded.pressure_margin_kpa")
    level = pn.ambient_pressure_pa + c.pressure_level_pa
    if not p[P_P_LO] < level < p[P_P_HI]:
        raise ControllerParameterError(
            f"pressure level {c.pressure_level_pa / 1e5:g} bar gauge must lie inside the "
            f"pressure range with its margins",
            source=f"{settings.source}: cascaded.pressure_level_bar")
    p[P_FRIC_VEL] = c.friction_velocity_m_s
    p[P_FORCE_FILTER] = 1.0 if c.force_filter_s <= 0 else 1.0 - math.exp(-dt / c.force_filter_s)
    p[GEO0:GEO0 + N_GEOMETRY] = geometry_vector(nominal.geometry)
    k0, k1, k_i = position_gains(c.outer_bandwidth_hz, c.outer_damping, c.integral_ratio)
    for i, cyl in enumerate(nominal.cylinders):
        o = CYL0 + NCYL_PAR * i
        m = cyl.reduced_mass_kg
        p[o + C_MASS] = m
        p[o + C_INV_MASS] = 1.0 / m
        p[o + C_AREA_A] = cyl.area_a_m2
        p[o + C_AREA_B] = cyl.area_b_m2
        p[o + C_VA0] = cyl.dead_volume_a_m3
        p[o + C_VB0] = cyl.dead_volume_b_m3
        p[o + C_STROKE] = cyl.stroke_m
        p[o + C_AMB_FORCE] = pn.ambient_pressure_pa * (cyl.area_a_m2 - cyl.area_b_m2)
        p[o + C_K0] = k0
        p[o + C_K1] = k1
        p[o + C_KI] = k_i
        p[o + C_INT_LIMIT] = c.integral_limit_n / (m * k_i) if k_i > 0 else 0.0
        p[o + C_LEVEL_SUM] = (cyl.area_a_m2 + cyl.area_b_m2) * level
        p[o + C_LX], p[o + C_LV], p[o + C_LF] = observer_gain(m, dt, c.observer_bandwidth_hz)
        p[o + C_FRIC_FF] = c.friction_feedforward * cyl.coulomb_force_n
    for k, v in enumerate(nominal.valves):
        o = VALVE0 + NVALVE_PAR * k
        p[o + V_SPOOL_A] = math.exp(-dt / v.spool_time_constant_s)
        p[o + V_KP], p[o + V_SPOOL_GAIN] = pressure_loop_gains(
            dt, v.spool_time_constant_s, c.pressure_time_constant_s, c.spool_pole_s)
    return p


class CascadedController:
    """The cascaded controller of the rig, for Python callers and compiled loops.

    Parameters
    ----------
    nominal : RigParams
        The controller's nominal rig (never the twin's true one).
    valve_map : ValveMap
        Identified valve maps (:func:`~tumourmimic.control.identification.identify_valves`).
    params : ControllerParams, optional
        Settings; the shipped ``controller.toml`` when None.

    Attributes
    ----------
    kernel : numba dispatcher
        :func:`cascaded_step`, ``kernel(state, param_vector, table, sensors, ref, u_out, diag)``.
    reset_kernel : numba dispatcher
        :func:`cascaded_reset`, ``reset_kernel(state, param_vector, table, sensors)``.
    state : ndarray, shape (NSTATE,)
    param_vector : ndarray, shape (NPARAM,)
    table : ndarray, the packed valve map
    diag : ndarray, shape (N_DIAG,), diagnostics of the last step
    dt_s : float, s, the control sample time the kernel must be called at
    """

    name = "cascaded"
    kernel = staticmethod(cascaded_step)
    reset_kernel = staticmethod(cascaded_reset)

    def __init__(self, nominal: RigParams, valve_map: ValveMap,
                 params: ControllerParams | None = None):
        self.nominal = nominal
        self.valve_map = valve_map
        self.params = params or load_controller_params()
        self.param_vector = pack_cascaded_params(nominal, self.params)
        self.table = valve_map.packed()
        self.state = np.zeros(NSTATE)
        self.diag = np.zeros(N_DIAG)
        self.dt_s = self.params.rates.dt_s
        self._u = np.zeros(N_VALVE_INPUTS)

    def reset(self, sensors: np.ndarray) -> None:
        """Start at rest at the measured state (see :func:`cascaded_reset`)."""
        self.reset_kernel(self.state, self.param_vector, self.table, _sensors(sensors))

    def step(self, sensors: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """One control sample: sensors (9,) and reference flag (4, 3) -> valve inputs (6,)."""
        ref = np.ascontiguousarray(ref, dtype=np.float64)
        if ref.shape != (4, N_CYLINDERS):
            raise ValueError(f"ref must have shape (4, 3), got {ref.shape}")
        self.kernel(self.state, self.param_vector, self.table, _sensors(sensors), ref, self._u,
                    self.diag)
        return self._u.copy()


def _sensors(sensors: np.ndarray) -> np.ndarray:
    s = np.ascontiguousarray(sensors, dtype=np.float64)
    if s.shape != (N_SENSORS,):
        raise ValueError(f"sensors must have shape ({N_SENSORS},), got {s.shape}")
    return s
