r"""The cascaded flatness-based controller of the three cylinders (``docs/MODEL.md``, section 7).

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
   control rate anyway; holding its compensation for a whole outer sample would limit
   the outer bandwidth to about 30 Hz;
5. per chamber the inverse pressure dynamics, the inverse valve map and the spool
   feedback (:mod:`tumourmimic.control.pressure_loop`), giving ``u`` in [-1, 1].

Optionally (``friction_observer = "lugre"``) the observer carries the nominal LuGre
friction model and the position law compensates its friction estimate along with
``F_U`` (:mod:`tumourmimic.control.observer`); between outer samples the desired force
follows the change of that sum.

An optional friction feed-forward (nominal Coulomb, viscous and Stribeck force along the
reference velocity) is off by default: on the twin it does not lower the error (the
observer already carries the friction).

Everything runs in one numba kernel :func:`cascaded_step` over float64 arrays; the class
:class:`CascadedController` builds the arrays from the nominal rig, the identified valve
map and the settings, and wraps the kernel for Python callers. A compiled closed loop
calls ``controller.kernel(state, param_vector, table, sensors, ref, u_out, diag)``
directly (and ``controller.reset_kernel(state, param_vector, table, sensors)`` first).

Array layouts (named once, in :mod:`tumourmimic.control._kernels`, re-exported here):

- ``param_vector``: top-level entries ``CP_*``, the nominal mechanism at ``CP_KIN``
  (:func:`~tumourmimic.rig._kinematics_kernels.pack_kinematics`), per cylinder a block
  of ``N_CC`` at ``CP_CYL + N_CC i`` (offsets ``CC_*``), per valve a block of ``N_CV``
  at ``CP_VALVE + N_CV k`` (offsets ``CV_*``);
- ``state``: ``CT_COUNT``, per cylinder a block of ``N_CS`` at ``CT_CYL + N_CS i``
  (offsets ``CS_*``);
- ``diag`` (shape (``N_DIAG``,)): ``D_F_U`` (3, N, estimated disturbance ``F_U``),
  ``D_P_D`` (6, Pa, desired pressures in valve order), ``D_FORCE_D`` (3, N), ``D_X_HAT``
  (3, m), ``D_V_HAT`` (3, m/s), ``D_SAT`` (3, force allocation saturation flags).
"""

from __future__ import annotations

import math

import numpy as np

from tumourmimic.control import _kernels as k
from tumourmimic.control._kernels import (
    CC_AMB_FORCE,
    CC_AREA_A,
    CC_AREA_B,
    CC_INT_LIMIT,
    CC_INV_MASS,
    CC_K0,
    CC_K1,
    CC_KI,
    CC_LEVEL_SUM,
    CC_LF,
    CC_LV,
    CC_LX,
    CC_MASS,
    CC_STROKE,
    CC_VA0,
    CC_VB0,
    CP_CYL,
    CP_DIVIDER,
    CP_DT,
    CP_DT_OUTER,
    CP_FORCE_FILTER,
    CP_FRIC_VEL,
    CP_KIN,
    CP_N_POLY,
    CP_P_AMB,
    CP_P_HI,
    CP_P_LO,
    CP_RT,
    CP_VALVE,
    CV_KP,
    CV_SPOOL_A,
    CV_SPOOL_GAIN,
    D_F_U,
    D_FORCE_D,
    D_P_D,
    D_SAT,
    D_V_HAT,
    D_X_HAT,
    N_CC,
    N_CV,
    N_DIAG,
    NPARAM,
    NSTATE,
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
from tumourmimic.rig._kinematics_kernels import pack_kinematics
from tumourmimic.rig.params import CylinderParams, RigParams, ValveParams
from tumourmimic.rig.ports import N_VALVE_INPUTS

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
]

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
    # NaN until written: a slot the packer forgot shows up in the tests.
    p = np.full(NPARAM, np.nan)
    _pack_globals(p, nominal, settings)
    for i, cyl in enumerate(nominal.cylinders):
        _pack_cylinder(p, CP_CYL + N_CC * i, i, cyl, nominal, settings)
    for kv, v in enumerate(nominal.valves):
        _pack_valve(p, CP_VALVE + N_CV * kv, kv, v, settings)
    return p


def _pack_valve(p: np.ndarray, o: int, kv: int, v: ValveParams,
                settings: ControllerParams) -> None:
    # The CV_* block of valve kv at p[o:]: its spool model and pressure-loop gains.
    c = settings.cascaded.for_cylinder(kv // 2)  # valves 2 i, 2 i + 1 feed cylinder i
    dt = settings.rates.dt_s
    # The spool as a first-order lag of the same low-frequency phase (the second-order
    # spool's 2 zeta / w_n): what a 1 kHz pressure loop can model of a 100 Hz spool.
    p[o + CV_SPOOL_A] = math.exp(-dt / v.spool_lag_s)
    p[o + CV_KP], p[o + CV_SPOOL_GAIN] = pressure_loop_gains(
        dt, v.spool_lag_s, c.pressure_time_constant_s, c.spool_pole_s)


def _pack_globals(p: np.ndarray, nominal: RigParams, settings: ControllerParams) -> None:
    # The top-level CP_* entries and the nominal mechanism; checks the pressure range.
    c = settings.cascaded
    r = settings.rates
    pn = nominal.pneumatics
    dt = r.dt_s
    p[CP_DT] = dt
    p[CP_DT_OUTER] = dt * r.outer_divider
    p[CP_DIVIDER] = r.outer_divider
    p[CP_P_AMB] = pn.ambient_pressure_pa
    p[CP_N_POLY] = pn.polytropic_exponent
    p[CP_RT] = pn.gas_constant_j_kg_k * pn.supply_temperature_k
    p[CP_P_LO] = pn.ambient_pressure_pa + c.pressure_margin_pa
    p[CP_P_HI] = pn.supply_pressure_pa - c.pressure_margin_pa
    if p[CP_P_HI] <= p[CP_P_LO]:
        raise ControllerParameterError(
            f"pressure margin {c.pressure_margin_pa / 1e3:g} kPa leaves no pressure range "
            f"between ambient and supply",
            source=f"{settings.source}: cascaded.pressure_margin_kpa")
    for i in range(len(nominal.cylinders)):
        level_i = c.for_cylinder(i).pressure_level_pa
        if not p[CP_P_LO] < pn.ambient_pressure_pa + level_i < p[CP_P_HI]:
            raise ControllerParameterError(
                f"pressure level {level_i / 1e5:g} bar gauge (cylinder {i + 1}) must lie "
                f"inside the pressure range with its margins",
                source=f"{settings.source}: cascaded.pressure_level_bar")
    p[CP_FRIC_VEL] = c.friction_velocity_m_s
    p[k.CP_FAST_DOB] = 1.0 if c.disturbance_at_control_rate else 0.0
    f_po = c.pressure_observer_hz
    p[k.CP_PF_GAIN] = 1.0 if f_po <= 0 else 1.0 - math.exp(-2.0 * math.pi * f_po * dt)
    p[k.CP_DZ_FRACTION] = c.deadzone_linear_fraction
    p[CP_FORCE_FILTER] = 1.0 if c.force_filter_s <= 0 else 1.0 - math.exp(-dt / c.force_filter_s)
    pack_kinematics(nominal.geometry, p, CP_KIN)
    counts = nominal.sensors.encoder_counts_per_rev
    p[k.CP_ENC_QUANTUM] = 2.0 * math.pi / counts if counts > 0 else 0.0
    p[k.CP_FRIC_PREDICT] = c.friction_prediction_s


def _pack_cylinder(p: np.ndarray, o: int, i: int, cyl: CylinderParams, nominal: RigParams,
                   settings: ControllerParams) -> None:
    # The CC_* block of cylinder i at p[o:]: nominal mechanics, gains, observer, friction.
    c = settings.cascaded.for_cylinder(i)  # per-cylinder settings resolved
    pn = nominal.pneumatics
    dt = settings.rates.dt_s
    k0, k1, k_i = position_gains(c.outer_bandwidth_hz, c.outer_damping, c.integral_ratio)
    level = pn.ambient_pressure_pa + c.pressure_level_pa
    m = cyl.reduced_mass_kg
    p[o + CC_MASS] = m
    p[o + CC_INV_MASS] = 1.0 / m
    p[o + CC_AREA_A] = cyl.area_a_m2
    p[o + CC_AREA_B] = cyl.area_b_m2
    p[o + CC_VA0] = cyl.dead_volume_a_m3
    p[o + CC_VB0] = cyl.dead_volume_b_m3
    p[o + CC_STROKE] = cyl.stroke_m
    p[o + CC_AMB_FORCE] = pn.ambient_pressure_pa * (cyl.area_a_m2 - cyl.area_b_m2)
    p[o + CC_K0] = k0
    p[o + CC_K1] = k1
    p[o + CC_KI] = k_i
    p[o + CC_INT_LIMIT] = c.integral_limit_n / (m * k_i) if k_i > 0 else 0.0
    p[o + CC_LEVEL_SUM] = (cyl.area_a_m2 + cyl.area_b_m2) * level
    lugre = (c.friction_observer == "lugre" and cyl.lugre_sigma0_n_m > 0.0
             and c.friction_model_scale > 0.0 and i in c.friction_cylinders)
    # kappa scales every force of the model (sigma_0, sigma_1, sigma_2, F_C, F_S): the
    # bristle rate a = sigma_0 |v| / g, hence z, is unchanged, the friction scales.
    kappa = c.friction_model_scale if lugre else 0.0
    if lugre and c.friction_observer_gains == "presliding":
        gains = lugre_observer_gain(m, dt, c.observer_bandwidth_hz,
                                    kappa * cyl.lugre_sigma0_n_m,
                                    kappa * cyl.lugre_sigma1_n_s_m,
                                    kappa * cyl.lugre_sigma2_n_s_m)
    else:
        gains = observer_gain(m, dt, c.observer_bandwidth_hz)
    p[o + CC_LX], p[o + CC_LV], p[o + CC_LF] = gains
    # the NOMINAL LuGre parameters of the rig file (the twin's true ones differ); all
    # zero when the observer carries no friction model
    p[o + k.CC_LG_ON] = 1.0 if lugre else 0.0
    p[o + k.CC_LG_SIGMA0] = kappa * cyl.lugre_sigma0_n_m
    p[o + k.CC_LG_SIGMA1] = kappa * cyl.lugre_sigma1_n_s_m
    p[o + k.CC_LG_SIGMA2] = kappa * cyl.lugre_sigma2_n_s_m
    p[o + k.CC_LG_FC] = kappa * cyl.coulomb_force_n
    p[o + k.CC_LG_FSC] = kappa * (cyl.static_force_n - cyl.coulomb_force_n)
    cell = i < 2 and c.encoder_observer == "cell" and p[k.CP_ENC_QUANTUM] > 0.0
    p[o + k.CC_QUANTISED] = 1.0 if cell else 0.0
    (p[o + k.CC_KF_QV], p[o + k.CC_KF_QF], p[o + k.CC_KF_R0], p[o + k.CC_KF_CELL_VAR],
     p[o + k.CC_KF_P0F], p[o + k.CC_KF_BOUND]) = (cell_filter_noise(
        m, dt, cyl.area_a_m2, cyl.area_b_m2, nominal.sensors.pressure_noise_pa,
        c.cell_force_noise_n_sqrt_s, c.cell_edge_noise_m,
        cell_quantum_m(nominal.geometry, i, p[k.CP_ENC_QUANTUM]), c.cell_bound_cells)
        if cell else (0.0,) * 6)
    kappa = c.friction_feedforward
    p[o + k.CC_FRIC_FF] = kappa * cyl.coulomb_force_n
    p[o + k.CC_FRIC_STRIBECK] = kappa * c.friction_stribeck * (cyl.static_force_n
                                                              - cyl.coulomb_force_n)
    p[o + k.CC_FRIC_VISC] = kappa * cyl.lugre_sigma2_n_s_m
    p[o + k.CC_INV_VS2] = 1.0 / cyl.stribeck_velocity_m_s**2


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
