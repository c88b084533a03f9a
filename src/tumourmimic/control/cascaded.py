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
4. between outer samples the desired force moves on along its rate and, with
   ``disturbance_at_control_rate`` (default), follows the observer's latest disturbance
   estimate, :math:`\Delta F_d(t) = \Delta F_{d,k} + (t - t_k) \Delta\dot F_{d,k}
   + \hat F_U(t) - \hat F_U(t_k)`, and is allocated again (without it the desired
   pressures move on along their rates, a first-order hold). The observer runs at the
   control rate anyway; holding its compensation for a whole outer sample was what
   limited the outer bandwidth to about 30 Hz;
5. per chamber the inverse pressure dynamics, the inverse valve map and the spool
   feedback (:mod:`tumourmimic.control.pressure_loop`), giving ``u`` in [-1, 1].

Optionally (``friction_observer = "lugre"``) the observer carries the nominal LuGre
friction model and the position law compensates its friction estimate along with
``F_U`` (:mod:`tumourmimic.control.observer`); between outer samples the desired force
follows the change of that sum.

An optional friction feed-forward (nominal Coulomb, viscous and Stribeck force along the
reference velocity) is off by default: on the twin it did not pay (the observer already
carries the friction).

Everything runs in one numba kernel :func:`cascaded_step` over float64 arrays; the class
:class:`CascadedController` builds the arrays from the nominal rig, the identified valve
map and the settings, and wraps the kernel for Python callers. A compiled closed loop
calls ``controller.kernel(state, param_vector, table, sensors, ref, u_out, diag)``
directly (and ``controller.reset_kernel(state, param_vector, table, sensors)`` first).

Array layouts (named once, in :mod:`tumourmimic.control._kernels`, re-exported here):

- ``param_vector``: globals ``P_*``, the two slider-cranks at ``GEO0``, per cylinder a
  block of ``NCYL_PAR`` at ``CYL0 + NCYL_PAR i`` (offsets ``C_*``), per valve a block of
  ``NVALVE_PAR`` at ``VALVE0 + NVALVE_PAR k`` (offsets ``V_*``);
- ``state``: ``S_COUNT``, per cylinder a block of ``NCYL_STATE`` at
  ``SC0 + NCYL_STATE i`` (offsets ``X_HAT`` ...);
- ``diag`` (shape (``N_DIAG``,)): ``D_F_U`` (3, N, estimated disturbance ``F_U``),
  ``D_P_D`` (6, Pa, desired pressures in valve order), ``D_FORCE_D`` (3, N), ``D_X_HAT``
  (3, m), ``D_V_HAT`` (3, m/s), ``D_SAT`` (3, force allocation saturation flags).
"""

from __future__ import annotations

import math

import numpy as np

from tumourmimic.control import _kernels as k
from tumourmimic.control._kernels import (
    C_AMB_FORCE,
    C_AREA_A,
    C_AREA_B,
    C_INT_LIMIT,
    C_INV_MASS,
    C_K0,
    C_K1,
    C_KI,
    C_LEVEL_SUM,
    C_LF,
    C_LV,
    C_LX,
    C_MASS,
    C_STROKE,
    C_VA0,
    C_VB0,
    CYL0,
    D_F_U,
    D_FORCE_D,
    D_P_D,
    D_SAT,
    D_V_HAT,
    D_X_HAT,
    GEO0,
    N_DIAG,
    NCYL_PAR,
    NPARAM,
    NSTATE,
    NVALVE_PAR,
    P_DIVIDER,
    P_DT,
    P_DT_OUTER,
    P_FORCE_FILTER,
    P_FRIC_VEL,
    P_N_POLY,
    P_P_AMB,
    P_P_HI,
    P_P_LO,
    P_RT,
    V_KP,
    V_SPOOL_A,
    V_SPOOL_GAIN,
    VALVE0,
    cascaded_reset,
    cascaded_step,
)
from tumourmimic.control.observer import (
    cell_filter_noise,
    cell_quantum_m,
    lugre_observer_gain,
    observer_gain,
)
from tumourmimic.control.parameters import ControllerParams, load_controller_params
from tumourmimic.control.position_loop import position_gains
from tumourmimic.control.pressure_loop import pressure_loop_gains
from tumourmimic.control.stepping import KernelStepping
from tumourmimic.control.valve_map import ValveMap
from tumourmimic.errors import ControllerParameterError
from tumourmimic.rig.params import Geometry, RigParams
from tumourmimic.rig.ports import N_VALVE_INPUTS, SENSOR_PRESSURE0, SENSOR_X3

__all__ = [
    "D_FORCE_D",
    "D_F_U",
    "D_P_D",
    "D_SAT",
    "D_V_HAT",
    "D_X_HAT",
    "NPARAM",
    "NSTATE",
    "N_DIAG",
    "CascadedController",
    "cascaded_reset",
    "cascaded_step",
    "pack_cascaded_params",
    "pack_cranks",
]

# The kernels index the sensor vector with their own constants (they import no other
# module's globals, see tumourmimic.control._kernels); they must agree with the ports.
assert (k._SENSOR_X3, k._SENSOR_P0) == (SENSOR_X3, SENSOR_PRESSURE0)


def pack_cranks(geometry: Geometry, out: np.ndarray, base: int) -> None:
    """Write the two slider-cranks ``(a, r, gamma0, s_home, x_home)`` at ``out[base:]``.

    The kernels' :func:`~tumourmimic.control._kernels.crank_position` evaluates
    ``T1^-1`` of :mod:`tumourmimic.rig.kinematics` with them:
    ``x_C = sqrt(a^2 + r^2 - 2 a r cos(theta + gamma0)) - s_home + x_home``.
    """
    for i in range(2):
        a = geometry.base_distance_m[i]
        r = geometry.lever_arm_m[i]
        g0 = geometry.crank_angle_home_rad[i]
        o = base + k.NCRANK_PAR * i
        out[o + k.K_A] = a
        out[o + k.K_R] = r
        out[o + k.K_GAMMA0] = g0
        out[o + k.K_S_HOME] = math.sqrt(a * a + r * r - 2.0 * a * r * math.cos(g0))
        out[o + k.K_X_HOME] = geometry.home_cylinder_position_m[i]


def pack_cascaded_params(nominal: RigParams, settings: ControllerParams) -> np.ndarray:
    """The kernel's parameter vector from the nominal rig and the settings.

    Gains: :func:`~tumourmimic.control.position_loop.position_gains` (outer bandwidth,
    damping, integral ratio), :func:`~tumourmimic.control.observer.observer_gain` (observer
    bandwidth, at the control rate),
    :func:`~tumourmimic.control.pressure_loop.pressure_loop_gains` (pressure time constant,
    spool pole, nominal spool time constant). Settings given per cylinder
    (:data:`~tumourmimic.control.parameters.PER_CYLINDER_FIELDS`) are resolved with
    :meth:`~tumourmimic.control.parameters.CascadedParams.for_cylinder`: cylinder ``i``
    gets its gains, level and friction model; its valves ``2 i``, ``2 i + 1`` its pressure
    loop.

    Raises
    ------
    ControllerParameterError
        A pressure margin or level that does not fit between ambient and supply.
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
    for i in range(len(nominal.cylinders)):
        level_i = c.for_cylinder(i).pressure_level_pa
        if not p[P_P_LO] < pn.ambient_pressure_pa + level_i < p[P_P_HI]:
            raise ControllerParameterError(
                f"pressure level {level_i / 1e5:g} bar gauge (cylinder {i + 1}) must lie "
                f"inside the pressure range with its margins",
                source=f"{settings.source}: cascaded.pressure_level_bar")
    p[P_FRIC_VEL] = c.friction_velocity_m_s
    p[k.P_FAST_DOB] = 1.0 if c.disturbance_at_control_rate else 0.0
    f_po = c.pressure_observer_hz
    p[k.P_PF_GAIN] = 1.0 if f_po <= 0 else 1.0 - math.exp(-2.0 * math.pi * f_po * dt)
    p[k.P_DZ_FRACTION] = c.deadzone_linear_fraction
    p[P_FORCE_FILTER] = 1.0 if c.force_filter_s <= 0 else 1.0 - math.exp(-dt / c.force_filter_s)
    pack_cranks(nominal.geometry, p, GEO0)
    counts = nominal.sensors.encoder_counts_per_rev
    p[k.P_ENC_QUANTUM] = 2.0 * math.pi / counts if counts > 0 else 0.0
    p[k.P_FRIC_PREDICT] = c.friction_prediction_s
    c_all = c
    for i, cyl in enumerate(nominal.cylinders):
        c = c_all.for_cylinder(i)  # per-cylinder settings resolved
        k0, k1, k_i = position_gains(c.outer_bandwidth_hz, c.outer_damping, c.integral_ratio)
        level = pn.ambient_pressure_pa + c.pressure_level_pa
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
        lugre = (c.friction_observer == "lugre" and cyl.lugre_sigma0_n_m > 0.0
                 and c.friction_model_scale > 0.0 and i in c.friction_cylinders)
        # kappa scales every force of the model (sigma_0, sigma_1, sigma_2, F_C, F_S): the
        # bristle rate a = sigma_0 |v| / g, hence z, is unchanged, the friction scales.
        kappa = c.friction_model_scale
        if lugre and c.friction_observer_gains == "presliding":
            gains = lugre_observer_gain(m, dt, c.observer_bandwidth_hz,
                                        kappa * cyl.lugre_sigma0_n_m,
                                        kappa * cyl.lugre_sigma1_n_s_m,
                                        kappa * cyl.lugre_sigma2_n_s_m)
        else:
            gains = observer_gain(m, dt, c.observer_bandwidth_hz)
        p[o + C_LX], p[o + C_LV], p[o + C_LF] = gains
        if lugre:
            # the NOMINAL LuGre parameters of the rig file (the twin's true ones differ)
            p[o + k.C_LG_ON] = 1.0
            p[o + k.C_LG_SIGMA0] = kappa * cyl.lugre_sigma0_n_m
            p[o + k.C_LG_SIGMA1] = kappa * cyl.lugre_sigma1_n_s_m
            p[o + k.C_LG_SIGMA2] = kappa * cyl.lugre_sigma2_n_s_m
            p[o + k.C_LG_FC] = kappa * cyl.coulomb_force_n
            p[o + k.C_LG_FSC] = kappa * (cyl.static_force_n - cyl.coulomb_force_n)
        if i < 2 and c.encoder_observer == "cell" and p[k.P_ENC_QUANTUM] > 0.0:
            p[o + k.C_QUANTISED] = 1.0
            (p[o + k.C_KF_QV], p[o + k.C_KF_QF], p[o + k.C_KF_R0], p[o + k.C_KF_CELL_VAR],
             p[o + k.C_KF_P0F], p[o + k.C_KF_BOUND]) = cell_filter_noise(
                m, dt, cyl.area_a_m2, cyl.area_b_m2, nominal.sensors.pressure_noise_pa,
                c.cell_force_noise_n_sqrt_s, c.cell_edge_noise_m,
                cell_quantum_m(nominal.geometry, i, p[k.P_ENC_QUANTUM]), c.cell_bound_cells)
        kappa = c.friction_feedforward
        p[o + k.C_FRIC_FF] = kappa * cyl.coulomb_force_n
        p[o + k.C_FRIC_STRIBECK] = kappa * c.friction_stribeck * (cyl.static_force_n
                                                                 - cyl.coulomb_force_n)
        p[o + k.C_FRIC_VISC] = kappa * cyl.lugre_sigma2_n_s_m
        p[o + k.C_INV_VS2] = 1.0 / cyl.stribeck_velocity_m_s**2
    for kv, v in enumerate(nominal.valves):
        c = c_all.for_cylinder(kv // 2)  # valves 2 i, 2 i + 1 feed cylinder i
        o = VALVE0 + NVALVE_PAR * kv
        # The spool as a first-order lag of the same low-frequency phase (the second-order
        # spool's 2 zeta / w_n): what a 1 kHz pressure loop can model of a 100 Hz spool.
        p[o + V_SPOOL_A] = math.exp(-dt / v.spool_lag_s)
        p[o + V_KP], p[o + V_SPOOL_GAIN] = pressure_loop_gains(
            dt, v.spool_lag_s, c.pressure_time_constant_s, c.spool_pole_s)
    return p


class CascadedController(KernelStepping):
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
