r"""Calibration: fit the twin's physical parameters to the commissioning records.

Each group of parameters is fitted by :func:`scipy.optimize.least_squares` to the
experiments that see it, in the order the experiments were designed for:

1. supply pressure: the plateau of the ``supply`` record;
2. sensor zero offsets: the readings at rest against the A-side stops (``zero``), minus
   the stop's yield under the pushing force; the scale from the distance between the stops;
3. valves and dead volumes (``blocked``): per chamber the sonic conductance ``C``, the
   critical pressure ratio ``b`` and the dead volume ``V_0``. Every charge and discharge
   is simulated with the twin's own compiled kernels (pistons clamped; the state starts at
   the measured pressures with the spool open, 20 ms after the switch, so the spool
   model does not enter), and the residuals are the simulated minus the measured
   pressures. The three held positions separate ``C / V`` into ``C`` and ``V_0``;
4. friction and load (``sweep``): in the windows of constant speed the pneumatic force
   from the measured pressures, :math:`F = A_A p_A - A_B p_B - p_0 (A_A - A_B)`, balances
   the LuGre steady-state friction plus the gravity load,

   .. math::

       F = \mathrm{sgn}(v)\,\big(F_C + (F_S - F_C) e^{-(v/v_s)^2}\big) + \sigma_2 v
           + m_p\, w_i(x),

   with :math:`w_i(x)` the load per kilogram of payload from the kinematics; per cylinder
   ``F_C`` and ``sigma_2``, one payload mass ``m_p`` for all (both directions separate
   friction from load); a cylinder whose windows have about one speed takes ``sigma_2``
   from the damping its ``oscillation`` records measure (below), or else the nominal;
5. static friction (``breakaway``): the largest net force before the piston moves
   0.3 mm under the slow force ramp, both directions (:func:`fit_static_force`);
6. mass (``step``): the pressure steps while sliding are simulated with the twin's own
   kernels on the rig calibrated so far, from the measured state, driven by the recorded
   valve inputs; ``m`` (and one start-speed correction per record) from the steps at the
   fastest slide, about 40 mm/s, where the Stribeck term has died away (the slower
   slide's steps only when both fast ones were dropped) (:func:`fit_mass`); replaced,
   where the cylinder has ``oscillation`` records, by the mass read off their frequency
   response (:func:`fit_mass_oscillation`): force and position at the modulation's
   frequencies, :math:`\hat F = (k - m\omega^2 + i\omega c)\hat x`, with no friction or
   pneumatic model (the steps' fit trades the mass against the friction transient and
   the simulated valves: 15-33 % off on light pistons).

Not identified, kept nominal (and said so in the report): ``sigma_0`` (the encoders of
cylinders 1 and 2 resolve about 19 um of piston travel, coarser than the pre-sliding
deflection ``F_S / sigma_0`` of about 50 um), ``sigma_1`` (nothing excites the bristle
damping) and ``v_s``. The experiments are designed so that the parameters with a
tolerance do not depend on ``v_s`` instead: the mass from steps at several ``v_s``, and
``F_S`` from a force ramp slow enough that the piston breaks away within a few per cent
of ``F_S`` whatever ``v_s``. Fitting ``v_s`` to the slower steps (10-20 mm/s) was tried:
it came out 1.4 mm/s against a true 6.8 mm/s on one twin, and moved that ``F_S`` by 15 %.

Confidence intervals (95 %) come from the Jacobian at the solution,
:math:`\mathrm{cov} = s^2 (J^T J)^{-1}`, :math:`s^2 = \|r\|^2 / (m - n)`; parameters
fitted on a log scale get relative intervals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from tumourmimic.commission.experiments import (
    Record,
    pneumatic_force,
    positions_from_sensors,
    zero_offsets,
)
from tumourmimic.rig.params import N_CYLINDERS, N_VALVES, VALVE_NAMES, RigParams
from tumourmimic.rig.ports import SENSOR_PRESSURE0
from tumourmimic.twin import _kernels as tk
from tumourmimic.twin.model import load_forces

#: Samples after a valve switch that the valve fit leaves out (spool still moving), s.
SPOOL_SKIP_S = 0.02
#: Tolerances of the acceptance check: relative, or absolute (m) for the offsets.
TOLERANCES = {"reduced_mass_kg": 0.10, "coulomb_force_n": 0.15, "static_force_n": 0.15,
              "sonic_conductance_max_m3_s_pa": 0.05, "dead_volume_a_m3": 0.20,
              "dead_volume_b_m3": 0.20, "sensor_offset_m": 20e-6}


@dataclass
class Fitted:
    """One fitted parameter: value, 95 % interval half-width, unit, the experiment it came from."""

    value: float
    ci95: float
    unit: str
    source: str

    def as_dict(self) -> dict[str, Any]:
        return {"value": self.value, "ci95": self.ci95, "unit": self.unit,
                "source": self.source}


@dataclass
class Calibration:
    """The calibrated rig and the report of how it was found."""

    rig: RigParams
    parameters: dict[str, Fitted]
    residuals: dict[str, float]
    sensor_offsets_m: np.ndarray
    sensor_scale: np.ndarray
    figures_data: dict[str, Any] = field(default_factory=dict)


def _ci(res: Any) -> np.ndarray:
    j = res.jac
    m, n = j.shape
    dof = max(1, m - n)
    s2 = 2.0 * res.cost / dof
    if hasattr(j, "toarray"):
        j = j.toarray()
    try:
        cov = np.linalg.pinv(j.T @ j) * s2
    except np.linalg.LinAlgError:
        return np.full(n, np.inf)
    return 1.96 * np.sqrt(np.clip(np.diag(cov), 0.0, None))


def _by_kind(records: list[Record], kind: str) -> list[Record]:
    return [r for r in records if r.kind == kind]


def measured_state(rig: RigParams, x: np.ndarray, p6: np.ndarray, spools: np.ndarray
                   ) -> np.ndarray:
    r"""The twin's kernel state (shape (3, NSTATE)) at measured positions ``x`` (m) and
    pressures ``p6`` (Pa), at rest, spools at ``spools``: chamber air masses from the
    ideal gas law ``m = p (V_0 + A x) / (R T_S)`` (the B side's volume ``V_0 + A_B (L - x)``)."""
    pn = rig.pneumatics
    rt = pn.gas_constant_j_kg_k * pn.supply_temperature_k
    state = np.zeros((N_CYLINDERS, tk.NSTATE))
    for j, c in enumerate(rig.cylinders):
        state[j, tk.X] = x[j]
        state[j, tk.P_A], state[j, tk.P_B] = p6[2 * j], p6[2 * j + 1]
        state[j, tk.M_A] = p6[2 * j] * (c.dead_volume_a_m3 + c.area_a_m2 * x[j]) / rt
        state[j, tk.M_B] = p6[2 * j + 1] * (c.dead_volume_b_m3
                                            + c.area_b_m2 * (c.stroke_m - x[j])) / rt
        state[j, tk.SPOOL_A], state[j, tk.SPOOL_B] = spools[2 * j], spools[2 * j + 1]
    return state


def simulate_kernels(state: np.ndarray, u_seq: np.ndarray, packed: np.ndarray,
                     dt: float) -> np.ndarray:
    """The twin's compiled kernels from ``state`` under the inputs ``u_seq`` (N, 6) held
    for ``dt`` each (0.1 ms substeps); the states, shape (N + 1, 3, NSTATE)."""
    u_seq = np.ascontiguousarray(u_seq, dtype=float)
    n = u_seq.shape[0]
    states = np.empty((n + 1, N_CYLINDERS, tk.NSTATE))
    sensors = np.empty((n + 1, 9))
    tk.simulate(state, u_seq, packed, dt, max(1, round(dt / 1e-4)), np.zeros((n + 1, 7)),
                states, sensors)
    return states


# ----------------------------------------------------------------------------- valves


def _valve_windows(records: list[Record], dt: float) -> list[tuple[np.ndarray, float, int, int]]:
    """(sensors at the window, u, first, last) of every charge and discharge."""
    skip = round(SPOOL_SKIP_S / dt)
    out = []
    for rec in _by_kind(records, "blocked"):
        switch = int(rec.meta["switch_sample"])
        n = rec.u.shape[0]
        out.append((rec.sensors, float(rec.u[0, 0]), skip, switch))
        out.append((rec.sensors, float(rec.u[switch, 0]), switch + skip, n))
    return out


def fit_valves(records: list[Record], nominal: RigParams, offsets: np.ndarray,
               supply_pa: float, dt: float) -> tuple[RigParams, dict[str, Fitted], float,
                                                    dict[str, Any]]:
    """Fit ``C``, ``b`` per valve and ``V_0`` per chamber to the blocked-piston records."""
    windows = _valve_windows(records, dt)
    if not windows:
        return nominal, {}, math.nan, {}
    pn = nominal.pneumatics
    base = replace(nominal, pneumatics=replace(pn, supply_pressure_pa=supply_pa))
    # Per window: the measured pressures and positions at its first sample.
    data = []
    for sensors, u, first, last in windows:
        x = positions_from_sensors(sensors[first], nominal, offsets)[0]
        data.append((x, sensors[first, SENSOR_PRESSURE0:], u, last - first,
                     sensors[first + 1:last + 1, SENSOR_PRESSURE0:]))
    p_scale = max(nominal.sensors.pressure_noise_pa, 50.0)

    def rig_of(theta: np.ndarray) -> RigParams:
        c = np.exp(theta[0:6]) * np.array([v.sonic_conductance_max_m3_s_pa
                                           for v in nominal.valves])
        b = theta[6:12]
        v0 = np.exp(theta[12:18]) * np.array(
            [[cy.dead_volume_a_m3, cy.dead_volume_b_m3] for cy in nominal.cylinders]).ravel()
        valves = tuple(replace(v, sonic_conductance_max_m3_s_pa=float(c[k]),
                               critical_pressure_ratio=float(b[k]))
                       for k, v in enumerate(base.valves))
        cyls = tuple(replace(cy, dead_volume_a_m3=float(v0[2 * i]),
                             dead_volume_b_m3=float(v0[2 * i + 1]))
                     for i, cy in enumerate(base.cylinders))
        return replace(base, valves=valves, cylinders=cyls)  # type: ignore[arg-type]

    def simulate(rig: RigParams) -> list[np.ndarray]:
        packed = tk.pack_params(rig)
        for i in range(N_CYLINDERS):
            packed[tk.cylinder_offset(i) + tk.TC_CLAMPED] = 1.0
        out = []
        for x, p_start, u, n, _ in data:
            state = measured_state(rig, x, p_start, np.full(6, u))
            states = simulate_kernels(state, np.full((n, 6), u), packed, dt)
            out.append(states[1:, :, [tk.P_A, tk.P_B]].reshape(n, 6))
        return out

    def residual(theta: np.ndarray) -> np.ndarray:
        sims = simulate(rig_of(theta))
        return np.concatenate([((sim - d[4]) / p_scale).ravel(order="F")
                               for sim, d in zip(sims, data, strict=True)])

    theta0 = np.concatenate((np.zeros(6), [v.critical_pressure_ratio for v in nominal.valves],
                             np.zeros(6)))
    lo = np.concatenate((np.full(6, -1.5), np.full(6, 0.05), np.full(6, -2.5)))
    hi = np.concatenate((np.full(6, 1.5), np.full(6, 0.9), np.full(6, 2.5)))
    # Chamber k depends only on C_k, b_k, V0_k: a sparse Jacobian (3 groups of columns).
    n_rows = sum(d[3] for d in data) * 6
    sparsity = np.zeros((n_rows, 18), dtype=bool)
    row = 0
    for d in data:
        n = d[3]
        for k in range(6):
            sparsity[row + k * n:row + (k + 1) * n, [k, 6 + k, 12 + k]] = True
        row += 6 * n
    res = least_squares(residual, theta0, bounds=(lo, hi), jac_sparsity=sparsity,
                        x_scale="jac", xtol=1e-10, ftol=1e-10, max_nfev=200)
    ci = _ci(res)
    rig = rig_of(res.x)
    fitted: dict[str, Fitted] = {}
    for k, name in enumerate(VALVE_NAMES):
        c = rig.valves[k].sonic_conductance_max_m3_s_pa
        fitted[f"valve_{name}.sonic_conductance_max_m3_s_pa"] = Fitted(
            c, c * (math.exp(ci[k]) - 1.0), "m^3/(s Pa)", "blocked")
        fitted[f"valve_{name}.critical_pressure_ratio"] = Fitted(
            rig.valves[k].critical_pressure_ratio, float(ci[6 + k]), "1", "blocked")
        i, side = divmod(k, 2)
        v0 = rig.cylinders[i].dead_volume_a_m3 if side == 0 else rig.cylinders[i].dead_volume_b_m3
        fitted[f"cylinder_{i + 1}.dead_volume_{'ab'[side]}_m3"] = Fitted(
            v0, v0 * (math.exp(ci[12 + k]) - 1.0), "m^3", "blocked")
    rms_pa = float(np.sqrt(np.mean(res.fun**2))) * p_scale
    sims = simulate(rig)
    figure = {"measured": [d[4] for d in data], "simulated": sims}
    return rig, fitted, rms_pa, figure


# ----------------------------------------------------------------------------- friction


def _load_per_kg(x: np.ndarray, rig: RigParams) -> np.ndarray:
    unit = replace(rig, load=replace(rig.load, payload_mass_kg=1.0))
    return np.array([load_forces(xi, unit) for xi in x])


def sweep_points(records: list[Record], nominal: RigParams, offsets: np.ndarray,
                 dt: float, window_s: float = 0.05) -> dict[int, np.ndarray]:
    """Per cylinder: rows ``(v, F, x1, x2, x3)`` of the constant-speed windows of the sweeps."""
    w = max(4, round(window_s / dt))
    out: dict[int, list[np.ndarray]] = {i: [] for i in range(N_CYLINDERS)}
    tt = np.arange(w) * dt
    tc = tt - tt.mean()
    for rec in _by_kind(records, "sweep"):
        i = int(rec.meta["cylinder"])
        x = positions_from_sensors(rec.sensors, nominal, offsets)
        f = pneumatic_force(rec.sensors[:, SENSOR_PRESSURE0:], nominal)[:, i]
        m = x.shape[0] // w
        if m < 4:
            continue
        xx = x[:m * w, i].reshape(m, w)
        v = (xx - xx.mean(axis=1, keepdims=True)) @ tc / (tc @ tc)
        fm = f[:m * w].reshape(m, w).mean(axis=1)
        xm = x[:m * w].reshape(m, w, 3).mean(axis=1)
        for k in range(2, m - 1):
            steady = (abs(v[k]) > 2e-3 and abs(v[k - 1] - v[k]) < 0.02 * abs(v[k])
                      and abs(v[k + 1] - v[k]) < 0.02 * abs(v[k])
                      and abs(fm[k + 1] - fm[k - 1]) < 0.05 * abs(fm[k]) + 0.05)
            if steady:
                out[i].append(np.concatenate(([v[k], fm[k]], xm[k])))
    return {i: np.array(rows).reshape(-1, 5) for i, rows in out.items()}


#: Least ratio of the fastest to the slowest steady sweep speed of a cylinder for its
#: ``sigma_2`` to be fitted: at one speed ``F = sgn(v) F_C + sigma_2 v`` gives one number
#: for two parameters (both directions at one speed give the same number again).
SWEEP_SPEED_SPREAD_MIN = 1.25


def viscous_identifiable(points: np.ndarray) -> bool:
    """True when the steady sweep windows ``points`` (rows ``v, F, ...``) of a cylinder
    span enough speeds to tell ``sigma_2`` from ``F_C`` (:data:`SWEEP_SPEED_SPREAD_MIN`)."""
    speed = np.abs(points[:, 0])
    return bool(speed.size and speed.max() >= SWEEP_SPEED_SPREAD_MIN * speed.min())


def fit_friction_static(points: dict[int, np.ndarray], nominal: RigParams,
                        sigma2_known: dict[int, float] | None = None
                        ) -> tuple[dict[int, tuple[float, float]], float, np.ndarray, float,
                                   dict[str, Fitted]]:
    """``F_C``, ``sigma_2`` per cylinder and the payload mass from the steady sweep windows.

    The force of a steady window is ``F = sgn(v) F_C + sigma_2 v + m_p g_i(x)`` (``g_i``
    the load per kg of payload on cylinder ``i``). The Stribeck term is left out here (the
    windows are far above ``v_s``, where it is below 1e-3 of ``F_S - F_C``) and fitted
    with the breakaway and step records. A cylinder whose windows all have about one
    speed (:func:`viscous_identifiable`) takes ``sigma_2`` from ``sigma2_known`` (N s/m,
    measured by another experiment) or else keeps the nominal one, and fits ``F_C``
    alone. A solution with a negative force or payload (the data cannot place them) is
    fitted again with those bounded below by 0: the rig file never gets a value that the
    rig parser refuses.
    """
    cyls = [i for i in range(N_CYLINDERS) if points[i].shape[0] >= 4]
    if not cyls:
        return {}, nominal.load.payload_mass_kg, np.zeros(0), math.nan, {}
    loads = {i: _load_per_kg(points[i][:, 2:5], nominal)[:, i] for i in cyls}
    viscous = {i: viscous_identifiable(points[i]) for i in cyls}
    # theta: per cylinder F_C and (when identifiable) sigma_2, then the payload mass
    index: dict[int, tuple[int, int | None]] = {}
    theta0: list[float] = []
    for i in cyls:
        c = nominal.cylinders[i]
        index[i] = (len(theta0), len(theta0) + 1 if viscous[i] else None)
        theta0 += [c.coulomb_force_n, c.lugre_sigma2_n_s_m] if viscous[i] else [
            c.coulomb_force_n]
    theta0.append(nominal.load.payload_mass_kg)

    known = sigma2_known or {}

    def sigma2(theta: np.ndarray, i: int) -> float:
        k = index[i][1]
        if k is None:
            return known.get(i, nominal.cylinders[i].lugre_sigma2_n_s_m)
        return theta[k]

    def residual(theta: np.ndarray) -> np.ndarray:
        mp = theta[-1]
        out = []
        for i in cyls:
            v, f = points[i][:, 0], points[i][:, 1]
            fc, s2 = theta[index[i][0]], sigma2(theta, i)
            out.append(np.sign(v) * fc + s2 * v + mp * loads[i] - f)
        return np.concatenate(out)

    res = least_squares(residual, np.array(theta0), x_scale="jac")
    if np.any(res.x < 0.0):
        res = least_squares(residual, np.clip(np.array(theta0), 0.0, None),
                            bounds=(0.0, np.inf), x_scale="jac")
    ci = _ci(res)
    out = {i: (float(res.x[index[i][0]]), float(sigma2(res.x, i))) for i in cyls}
    fitted = {}
    for i in cyls:
        k_fc, k_s2 = index[i]
        fitted[f"cylinder_{i + 1}.coulomb_force_n"] = Fitted(res.x[k_fc], ci[k_fc], "N",
                                                             "sweep")
        if k_s2 is not None:
            fitted[f"cylinder_{i + 1}.lugre_sigma2_n_s_m"] = Fitted(res.x[k_s2], ci[k_s2],
                                                                    "N s/m", "sweep")
    fitted["load.payload_mass_kg"] = Fitted(res.x[-1], ci[-1], "kg", "sweep")
    rms = float(np.sqrt(np.mean(res.fun**2)))
    return out, float(res.x[-1]), ci, rms, fitted


# ----------------------------------------------------------------------------- mechanics


def _position_quantum(nominal: RigParams, i: int) -> float:
    # m: one encoder count in piston travel (cylinders 1, 2), the sensor's noise (3)
    if i < 2:
        return (2 * math.pi / nominal.sensors.encoder_counts_per_rev
                * nominal.geometry.lever_arm_m[i])
    return max(nominal.sensors.position_noise_m, nominal.sensors.position_resolution_m)


def _force_and_load(rec: Record, nominal: RigParams, offsets: np.ndarray, payload_kg: float,
                    i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rig_load = replace(nominal, load=replace(nominal.load, payload_mass_kg=payload_kg))
    x = positions_from_sensors(rec.sensors, nominal, offsets)
    f = pneumatic_force(rec.sensors[:, SENSOR_PRESSURE0:], nominal)[:, i]
    idx = np.arange(0, x.shape[0], 10)
    ld = np.interp(np.arange(x.shape[0]), idx,
                   np.array([load_forces(x[k], rig_load)[i] for k in idx]))
    return x[:, i], f, ld


def fit_static_force(records: list[Record], nominal: RigParams, offsets: np.ndarray,
                     statics: dict[int, tuple[float, float]], masses: dict[int, float],
                     payload_kg: float, dt: float, move_m: float = 3e-4
                     ) -> tuple[dict[int, float], dict[str, Fitted]]:
    r"""Per cylinder ``F_S`` from the breakaway records: the largest net force
    ``F - F_load`` (towards the ramp's direction) before the piston has moved ``move_m``,
    averaged over the two directions.

    Under a slow force ramp the LuGre bristles deflect quasi-statically,
    :math:`F = F_S (1 - e^{-\sigma_0 x / F_S})`, until the creep speed nears ``v_s`` and
    the piston breaks away: the peak force is ``F_S (1 - \epsilon)``, with
    :math:`\epsilon` a few per cent at the 4 N/s ramp (the creep at breakaway is
    ``v = \dot F / (\sigma_0 \epsilon)``). The reading needs neither ``sigma_0`` nor
    ``v_s``, which are not identified; a LuGre simulation of the ramp with their nominal
    values (tried) missed ``F_S`` by up to 40 % on a low-friction cylinder. ``masses`` and
    ``statics`` are not used (kept for the call's symmetry with the other fits).
    """
    del statics, masses, dt
    out: dict[int, float] = {}
    fitted: dict[str, Fitted] = {}
    for i in range(N_CYLINDERS):
        peaks = []
        for r in records:
            if r.kind != "breakaway" or int(r.meta["cylinder"]) != i:
                continue
            x, f, ld = _force_and_load(r, nominal, offsets, payload_kg, i)
            k, _ = breakaway_force(x, f, ld, move_m)
            if k < 1:
                continue
            peaks.append(float(np.max(int(r.meta["direction"]) * (f[:k] - ld[:k]))))
        if peaks:
            fs = float(np.mean(peaks))
            half = (1.96 * float(np.std(peaks, ddof=1)) / math.sqrt(len(peaks))
                    if len(peaks) > 1 else math.inf)
            out[i] = fs
            fitted[f"cylinder_{i + 1}.static_force_n"] = Fitted(fs, half, "N", "breakaway")
    return out, fitted


@dataclass
class Stiction:
    """The pre-sliding and Stribeck parameters of one cylinder fitted to its breakaways."""

    static_force_n: float
    stribeck_velocity_m_s: float
    sigma0_factor: float  # sigma_0 and sigma_1 relative to the nominal (one bristle factor)


# ----------------------------------------------------------------------------- whole


def with_friction(rig: RigParams, statics: dict[int, tuple[float, float]],
                  stiction: dict[int, Stiction], masses: dict[int, float]) -> RigParams:
    """``rig`` with the fitted friction (``F_C``, ``sigma_2``; ``F_S``, ``v_s``, bristle
    factor) and masses of the cylinders that have them.

    A cylinder with ``F_C`` but no stiction fit keeps its nominal ratio ``F_S / F_C``;
    ``F_S >= F_C`` always (the LuGre ``g(v)`` must not rise with speed).
    """
    cy = list(rig.cylinders)
    for i in range(N_CYLINDERS):
        c = cy[i]
        ch: dict[str, float] = {}
        if i in statics:
            ch["coulomb_force_n"], ch["lugre_sigma2_n_s_m"] = statics[i]
            ch["static_force_n"] = c.static_force_n * ch["coulomb_force_n"] / c.coulomb_force_n
        if i in stiction:
            st = stiction[i]
            ch["static_force_n"] = st.static_force_n
            ch["stribeck_velocity_m_s"] = st.stribeck_velocity_m_s
            ch["lugre_sigma0_n_m"] = c.lugre_sigma0_n_m * st.sigma0_factor
            ch["lugre_sigma1_n_s_m"] = c.lugre_sigma1_n_s_m * st.sigma0_factor
        if i in masses:
            ch["reduced_mass_kg"] = masses[i]
        if ch:
            fc = ch.get("coulomb_force_n", c.coulomb_force_n)
            ch["static_force_n"] = max(fc, ch.get("static_force_n", c.static_force_n))
            cy[i] = replace(c, **ch)
    return replace(rig, cylinders=tuple(cy))  # type: ignore[arg-type]


def _step_starts(records: list[Record], rig: RigParams, offsets: np.ndarray, i: int,
                 dt: float, fast: bool | None) -> list[tuple]:
    """Per step record of cylinder ``i``: ``(record, k0, v0, x_i, p, x)`` from 50 ms before
    the step on (``v0`` the line-fit speed before it). ``fast``: only the steps from the
    fastest slide (True), only the slower ones (False), all (None)."""
    steps = [r for r in records if r.kind == "step" and int(r.meta["cylinder"]) == i]
    fastest = max((float(r.meta.get("slide_vent_input", 0.0)) for r in steps), default=0.0)
    data = []
    for r in steps:
        is_fast = float(r.meta.get("slide_vent_input", 0.0)) >= fastest
        if fast is not None and is_fast != fast:
            continue
        x_all = positions_from_sensors(r.sensors, rig, offsets)
        k0 = int(r.meta["step_sample"]) - round(0.05 / dt)
        w = round(0.02 / dt)
        if k0 - w < 0:
            continue
        tt = np.arange(w) * dt
        v0 = float(np.polyfit(tt, x_all[k0 - w // 2:k0 - w // 2 + w, i], 1)[0])
        if abs(v0) < 3e-3:
            continue  # not sliding before the step: no clean start
        data.append((r, k0, v0, x_all[k0:, i], r.sensors[k0:, SENSOR_PRESSURE0:], x_all[k0]))
    return data


def fit_mass(records: list[Record], rig: RigParams, offsets: np.ndarray,
             statics: dict[int, tuple[float, float]], payload_kg: float, dt: float,
             stiction: dict[int, Stiction] | None = None
             ) -> tuple[dict[int, float], dict[str, Fitted], dict[int, float], dict[str, Any]]:
    """Per cylinder the moving mass ``m`` from the pressure steps of the fastest slide.

    From 50 ms before the step on, the whole record is simulated with the twin's own
    compiled kernels (:func:`tumourmimic.twin._kernels.simulate`) on the rig calibrated so
    far (valves, volumes, friction, payload), driven by the recorded valve inputs; the
    start is the measured state (positions, pressures, the speed from a line fit, the
    bristles at their steady deflection, the spools at the inputs held while sliding).
    ``m``, jointly with a factor on ``sigma_2`` (kept from the sweeps in the rig; it only
    frees the transient), minimises the residual of the position (in units of its
    resolution) and the cylinder's two pressures (in units of their noise). At the
    fastest slide (about 40 mm/s, several ``v_s``) the Stribeck term
    ``(F_S - F_C) e^{-(v/v_s)^2}`` has died away, so the mass does not depend on ``v_s``
    (at 10-20 mm/s it still does: with a nominal ``v_s`` the mass came out up to 24 %
    off).
    """
    out: dict[int, float] = {}
    fitted: dict[str, Fitted] = {}
    rms: dict[int, float] = {}
    figure: dict[str, Any] = {}
    p_scale = max(rig.sensors.pressure_noise_pa, 50.0)
    base = with_friction(replace(rig, load=replace(rig.load, payload_mass_kg=payload_kg)),
                         statics, stiction or {}, {})
    for i in range(N_CYLINDERS):
        if i not in statics:
            continue
        q = _position_quantum(rig, i)
        data = (_step_starts(records, rig, offsets, i, dt, fast=True)
                or _step_starts(records, rig, offsets, i, dt, fast=False))
        if not data:
            continue
        c0 = base.cylinders[i]

        def simulate(theta: np.ndarray, data: list = data, i: int = i, c0: Any = c0
                     ) -> list[tuple[np.ndarray, np.ndarray]]:
            cy = list(base.cylinders)
            cy[i] = replace(c0, reduced_mass_kg=c0.reduced_mass_kg * math.exp(theta[0]),
                            lugre_sigma2_n_s_m=c0.lugre_sigma2_n_s_m * math.exp(theta[1]))
            trial = replace(base, cylinders=tuple(cy))  # type: ignore[arg-type]
            packed = tk.pack_params(trial)
            out = []
            for n_rec, (r, k0, v0, _, p_meas, x0) in enumerate(data):
                v0 = v0 + 1e-3 * theta[2 + n_rec]  # nuisance: the start speed, mm/s
                state = measured_state(trial, x0, p_meas[0], r.u[k0])
                state[i, tk.V] = v0
                ci = trial.cylinders[i]
                g = ci.coulomb_force_n + (ci.static_force_n - ci.coulomb_force_n) * math.exp(
                    -(v0 / ci.stribeck_velocity_m_s) ** 2)
                state[i, tk.Z] = math.copysign(g / ci.lugre_sigma0_n_m, v0)
                states = simulate_kernels(state, r.u[k0:], packed, dt)
                out.append((states[:, i, tk.X], states[:, i, [tk.P_A, tk.P_B]]))
            return out

        def residual(theta: np.ndarray, data: list = data, q: float = q, i: int = i,
                     simulate: Any = simulate) -> np.ndarray:
            parts = []
            for (xs, ps), d in zip(simulate(theta), data, strict=True):
                parts.append((xs - d[3]) / q)
                parts.append(((ps - d[4][:, 2 * i:2 * i + 2]) / p_scale).ravel())
            return np.concatenate(parts)

        # theta: log factors of m and sigma_2 (the two trade off in the transient: the
        # speed settles with m / sigma_2; sigma_2 from the sweeps alone left the mass
        # 10-25 % off on a light piston), then one start-speed correction (mm/s) per
        # record: the line fit's speed error would otherwise drift the simulated position.
        n_par = 2 + len(data)
        res = least_squares(residual, np.zeros(n_par),
                            bounds=([-1.6, -1.0] + [-5.0] * len(data),
                                    [1.6, 1.0] + [5.0] * len(data)),
                            x_scale=[0.1, 0.1] + [0.5] * len(data), diff_step=1e-3)
        ci = _ci(res)
        val = c0.reduced_mass_kg * math.exp(res.x[0])
        out[i] = val
        fitted[f"cylinder_{i + 1}.reduced_mass_kg"] = Fitted(
            val, val * (math.exp(ci[0]) - 1), "kg", "step")
        sims = simulate(res.x)
        rms[i] = float(np.sqrt(np.mean(np.concatenate(
            [(sx - d[3]) ** 2 for (sx, _), d in zip(sims, data, strict=True)]))))
        figure[f"cylinder_{i + 1}"] = {"measured": [d[3] for d in data],
                                       "simulated": [sx for sx, _ in sims],
                                       "names": [d[0].name for d in data]}
    return out, fitted, rms, figure


def oscillation_response(rec: Record, rig: RigParams, offsets: np.ndarray,
                         payload_kg: float, dt: float, settle_s: float = 0.1,
                         min_speed_m_s: float = 4e-3) -> list[tuple[float, complex, complex]]:
    r"""Per excitation frequency of an ``oscillation`` record: ``(omega, X, H)``, with
    ``X`` the complex amplitude of the position and ``H = F / X`` that of the net force
    ``F_pneu - F_load`` over it (N/m); empty when fewer than four periods of the lowest
    frequency slid.

    From ``settle_s`` after the modulation starts to the record's end, or to where the
    speed (over 5 ms) first falls below ``min_speed_m_s`` (the piston slowing towards a
    stick: off the sliding branch), whole periods of the lowest frequency, position and
    net force are each fitted (linear least squares)
    by a cubic in time (the slide and the slow drift of the pressures) plus
    :math:`a_j \cos \omega_j t + b_j \sin \omega_j t` per frequency; the complex amplitude
    is :math:`a_j - i b_j`. On the sliding branch the piston obeys
    :math:`m \ddot x = F - F_C\,\mathrm{sgn}\,v - \sigma_2 v - k x` (``k`` what the load
    and a residual Stribeck slope leave), so :math:`H = k - m \omega^2 + i \omega c`.
    """
    i = int(rec.meta["cylinder"])
    direction = int(rec.meta["direction"])
    omegas = 2 * math.pi * np.asarray(rec.meta["freqs_hz"], dtype=float)
    x, f, ld = _force_and_load(rec, rig, offsets, payload_kg, i)
    k0 = int(rec.meta["modulation_sample"]) + round(settle_s / dt)
    per = round(2 * math.pi / (omegas.min() * dt))
    w = max(2, round(0.005 / dt))  # speed over 5 ms: two encoder counts at 8 mm/s
    v = direction * (x[k0 + w:] - x[k0:-w]) / (w * dt) if x.shape[0] > k0 + w else x[:0]
    # the analysed part ends where the piston first slows towards sticking (what follows,
    # a stick and a jump, is off the sliding branch) or where the record ends (at its end
    # of stroke, or at a speed trip: the readings until then are valid)
    slow = np.flatnonzero(v < min_speed_m_s)
    end = k0 + int(slow[0]) if slow.size else x.shape[0] - 1
    n = ((end - k0) // per) * per
    if n < 4 * per:
        return []
    xs, fs = x[k0:k0 + n], (f - ld)[k0:k0 + n]
    t = (np.arange(n) - 0.5 * (n - 1)) * dt
    tn = t / max(abs(t[0]), dt)
    cols = [np.ones(n), tn, tn**2, tn**3]
    for om in omegas:
        cols += [np.cos(om * t), np.sin(om * t)]
    a = np.column_stack(cols)
    cx, *_ = np.linalg.lstsq(a, xs, rcond=None)
    cf, *_ = np.linalg.lstsq(a, fs, rcond=None)
    out = []
    for j, om in enumerate(omegas):
        xa = complex(cx[4 + 2 * j], -cx[5 + 2 * j])
        fa = complex(cf[4 + 2 * j], -cf[5 + 2 * j])
        out.append((float(om), xa, fa / xa))
    return out


def fit_mass_oscillation(records: list[Record], rig: RigParams, offsets: np.ndarray,
                         payload_kg: float, dt: float
                         ) -> tuple[dict[int, float], dict[str, Fitted], dict[int, float]]:
    r"""Per cylinder the moving mass from its ``oscillation`` records.

    Every frequency of every record (:func:`oscillation_response`; a record that ended at
    a speed trip counts with the part it slid before) gives
    :math:`m_j = -\mathrm{Re}\,H_j / \omega_j^2` (the load's stiffness is already taken
    out with ``F_load``; on the sliding branch nothing else is spring-like) and
    :math:`c_j = \mathrm{Im}\,H_j / \omega_j` (a check on the sweeps' ``sigma_2``, and
    the ``sigma_2`` of a cylinder swept at about one speed, :func:`calibrate`). The mass
    is their mean weighted by the inverse variance of a position-noise-limited
    estimate, :math:`w_j = (|X_j| \omega_j^2 / |H_j|)^2`: the error of ``H`` scales with
    ``|H| / |X|``. No friction or pneumatic model enters: the force comes from the
    measured pressures. The 95 % interval is from the weighted scatter of the ``m_j``
    (infinite with one). Returns the masses, the fitted entries (mass and ``c``) and the
    weighted relative scatter of the ``m_j`` per cylinder.
    """
    out: dict[int, float] = {}
    fitted: dict[str, Fitted] = {}
    spread: dict[int, float] = {}
    for i in range(N_CYLINDERS):
        ms, cs, ws = [], [], []
        for r in records:
            if r.kind != "oscillation" \
                    or int(r.meta["cylinder"]) != i:
                continue
            for om, xa, h in oscillation_response(r, rig, offsets, payload_kg, dt):
                ms.append(-h.real / om**2)
                cs.append(h.imag / om)
                ws.append((abs(xa) * om**2 / abs(h)) ** 2)
        if not ms:
            continue
        w = np.array(ws) / np.sum(ws)
        m = float(w @ np.array(ms))
        if not m > 0.0:
            continue
        n = len(ms)
        sd = math.sqrt(float(w @ (np.array(ms) - m) ** 2) * n / (n - 1)) if n > 1 else math.inf
        half = 1.96 * sd * math.sqrt(float(w @ w))
        c = float(w @ np.array(cs))
        sd_c = (math.sqrt(float(w @ (np.array(cs) - c) ** 2) * n / (n - 1)) if n > 1
                else math.inf)
        out[i] = m
        fitted[f"cylinder_{i + 1}.reduced_mass_kg"] = Fitted(m, half, "kg", "oscillation")
        fitted[f"cylinder_{i + 1}.oscillation_damping_n_s_m"] = Fitted(
            c, 1.96 * sd_c * math.sqrt(float(w @ w)), "N s/m", "oscillation")
        spread[i] = sd / m
    return out, fitted, spread

def breakaway_force(x: np.ndarray, f: np.ndarray, ld: np.ndarray, move_m: float
                    ) -> tuple[int, float]:
    """Sample and net force ``F - F_load`` at which ``|x - x_0|`` first reaches ``move_m``."""
    moved = np.flatnonzero(np.abs(x - x[0]) >= move_m)
    if moved.size == 0:
        return -1, math.nan
    k = int(moved[0])
    return k, float(f[k] - ld[k])


def calibrate(records: list[Record], nominal: RigParams, dt: float = 1e-3) -> Calibration:
    """Fit every parameter group the records allow; the rest keep their nominal values."""
    params: dict[str, Fitted] = {}
    residuals: dict[str, float] = {}
    figures: dict[str, Any] = {}
    rig = nominal
    # 1. supply
    supply = _by_kind(records, "supply")
    supply_pa = nominal.pneumatics.supply_pressure_pa
    pn0 = nominal.pneumatics
    half = pn0.ambient_pressure_pa + 0.5 * (pn0.supply_pressure_pa - pn0.ambient_pressure_pa)
    if supply and np.mean(supply[0].sensors[-50:, SENSOR_PRESSURE0:]) < half:
        supply = []  # the supply check failed (supply off): nothing to fit from it
    if supply:
        tail = supply[0].sensors[-50:, SENSOR_PRESSURE0:]
        supply_pa = float(np.mean(tail))
        params["pneumatics.supply_pressure_pa"] = Fitted(
            supply_pa, 1.96 * float(np.std(tail.mean(axis=0))) / math.sqrt(6) + 1e-9, "Pa",
            "supply")
        rig = replace(rig, pneumatics=replace(rig.pneumatics, supply_pressure_pa=supply_pa))
    # 2. offsets and scale
    offsets = zero_offsets(records, nominal)
    scale = np.ones(N_CYLINDERS)
    for i in range(N_CYLINDERS):
        a = [r for r in records if r.kind == "zero" and r.meta["cylinder"] == i
             and r.meta["stop"] == "a"]
        b = [r for r in records if r.kind == "zero" and r.meta["cylinder"] == i
             and r.meta["stop"] == "b"]
        if a:
            params[f"sensor_{i + 1}.zero_offset_m"] = Fitted(float(offsets[i]), 5e-6, "m",
                                                             "zero")
        if a and b:
            xa = positions_from_sensors(a[0].sensors[-100:], nominal)[:, i].mean()
            xb = positions_from_sensors(b[0].sensors[-100:], nominal)[:, i].mean()
            scale[i] = (xb - xa) / nominal.cylinders[i].stroke_m
            params[f"sensor_{i + 1}.scale"] = Fitted(float(scale[i]), 1e-4, "1", "zero")
    # 3. valves and dead volumes
    rig_v, fitted_v, rms_pa, fig_v = fit_valves(records, rig, offsets, supply_pa, dt)
    if fitted_v:
        rig = rig_v
        params.update(fitted_v)
        residuals["blocked_pressure_rms_pa"] = rms_pa
        figures["blocked"] = fig_v
    # 4. friction (steady) and payload
    points = sweep_points(records, rig, offsets, dt)
    statics, payload, _, rms_f, fitted_f = fit_friction_static(points, rig)
    # A cylinder whose sweeps slid at about one speed (its fast sweeps tripped) cannot
    # tell sigma_2 from F_C; its modulated slides measure the damping c = sigma_2 directly
    # (dev twins, seeds 1-40, 95 cylinders: c / sigma_2 - 1 has median +1.3 %, 10th and
    # 90th percentiles -0.5 % and +3.7 %, largest 16.6 %): with it, F_C is fitted again
    # instead of taking the nominal sigma_2's error (seed 27 cylinder 1: F_C -23 % with
    # the nominal 30 N s/m, true 13.2).
    one_speed = [i for i in statics if f"cylinder_{i + 1}.lugre_sigma2_n_s_m" not in fitted_f]
    if one_speed:
        damping = fit_mass_oscillation(records, rig, offsets, payload, dt)[1]
        known = {}
        for i in one_speed:
            c = damping.get(f"cylinder_{i + 1}.oscillation_damping_n_s_m")
            if c is not None and c.value > 0.0:
                known[i] = c
        if known:
            statics, payload, _, rms_f, fitted_f = fit_friction_static(
                points, rig, {i: c.value for i, c in known.items()})
            for i, c in known.items():
                fitted_f[f"cylinder_{i + 1}.lugre_sigma2_n_s_m"] = Fitted(
                    c.value, c.ci95, "N s/m", "oscillation")
    if statics:
        params.update(fitted_f)
        residuals["sweep_force_rms_n"] = rms_f
        figures["sweep"] = points
    # 5. F_S (breakaway, the peak force before the piston moves), then the mass from the
    # fastest steps (no Stribeck term there). v_s stays nominal (module docstring).
    f_static, fitted_s = fit_static_force(records, rig, offsets, statics, {}, payload, dt)
    stiction = {i: Stiction(f, rig.cylinders[i].stribeck_velocity_m_s, 1.0)
                for i, f in f_static.items()}
    masses, fitted_m, rms_m, fig_m = fit_mass(records, rig, offsets, statics, payload, dt,
                                              stiction)
    # The oscillation records, where present, give the mass without a friction model:
    # they replace the steps' mass (the steps stay the fallback).
    masses_o, fitted_o, spread_o = fit_mass_oscillation(records, rig, offsets, payload, dt)
    masses.update(masses_o)
    fitted_m.update(fitted_o)
    for i, r in spread_o.items():
        residuals[f"cylinder_{i + 1}_oscillation_mass_relative_sd"] = r
    params.update(fitted_m)
    params.update(fitted_s)
    for i, r in rms_m.items():
        residuals[f"cylinder_{i + 1}_step_position_rms_m"] = r
    figures["step"] = fig_m
    rig = with_friction(rig, statics, stiction, masses)
    rig = replace(rig, load=replace(rig.load, payload_mass_kg=payload),
                  name=f"{nominal.name} [calibrated]")
    return Calibration(rig, params, residuals, offsets, scale, figures)


# ----------------------------------------------------------------------------- truth


def compare_with_truth(cal: Calibration, truth: RigParams, truth_offsets_m: np.ndarray
                       ) -> tuple[dict[str, float], dict[str, bool], bool]:
    """Relative errors (absolute in m for the offsets) and whether each is within tolerance."""
    errors: dict[str, float] = {}
    ok: dict[str, bool] = {}

    def rel(name: str, fit: float, true: float, tol_key: str) -> None:
        e = (fit - true) / true if true != 0 else math.inf
        errors[name] = float(e)
        ok[name] = bool(abs(e) <= TOLERANCES[tol_key])

    for i in range(N_CYLINDERS):
        c, t = cal.rig.cylinders[i], truth.cylinders[i]
        for key in ("reduced_mass_kg", "coulomb_force_n", "static_force_n",
                    "dead_volume_a_m3", "dead_volume_b_m3"):
            if f"cylinder_{i + 1}.{key}" in cal.parameters:
                rel(f"cylinder_{i + 1}.{key}", getattr(c, key), getattr(t, key), key)
        for key in ("stribeck_velocity_m_s", "lugre_sigma2_n_s_m"):
            if f"cylinder_{i + 1}.{key}" in cal.parameters:
                errors[f"cylinder_{i + 1}.{key}"] = float(
                    (getattr(c, key) - getattr(t, key)) / getattr(t, key))
        if f"sensor_{i + 1}.zero_offset_m" in cal.parameters:
            e = float(cal.sensor_offsets_m[i] - truth_offsets_m[i])
            errors[f"sensor_{i + 1}.zero_offset_m"] = e
            ok[f"sensor_{i + 1}.zero_offset_m"] = abs(e) <= TOLERANCES["sensor_offset_m"]
    for k, name in enumerate(VALVE_NAMES[:N_VALVES]):
        key = f"valve_{name}.sonic_conductance_max_m3_s_pa"
        if key in cal.parameters:
            rel(key, cal.rig.valves[k].sonic_conductance_max_m3_s_pa,
                truth.valves[k].sonic_conductance_max_m3_s_pa,
                "sonic_conductance_max_m3_s_pa")
            key_b = f"valve_{name}.critical_pressure_ratio"
            errors[key_b] = float((cal.rig.valves[k].critical_pressure_ratio
                                   - truth.valves[k].critical_pressure_ratio)
                                  / truth.valves[k].critical_pressure_ratio)
    if "load.payload_mass_kg" in cal.parameters:
        errors["load.payload_mass_kg"] = float(
            (cal.rig.load.payload_mass_kg - truth.load.payload_mass_kg)
            / truth.load.payload_mass_kg)
    # Every parameter with a tolerance must have been fitted: a missing one fails.
    for i in range(N_CYLINDERS):
        for key in ("reduced_mass_kg", "coulomb_force_n", "static_force_n",
                    "dead_volume_a_m3", "dead_volume_b_m3"):
            ok.setdefault(f"cylinder_{i + 1}.{key}", False)
        ok.setdefault(f"sensor_{i + 1}.zero_offset_m", False)
    for name in VALVE_NAMES:
        ok.setdefault(f"valve_{name}.sonic_conductance_max_m3_s_pa", False)
    return errors, ok, bool(all(ok.values()))
