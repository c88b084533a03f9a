r"""Valve identification on the plant: blocked-piston pressure sweeps, ISO 6358 fit.

The experiment, as on the real rig (all six valves at once, each chamber on its own since
the pistons are held):

1. hold the pistons (:meth:`Plant.hold_pistons`) and read their positions ``x`` from the
   sensors; chamber volumes ``V_A = V_A0 + A_A x``, ``V_B = V_B0 + A_B (L - x)`` from the
   NOMINAL dead volumes and areas;
2. for every test input ``u_i`` of the grid: precondition every chamber to the far end of
   the pressure range (vent fully before a filling input, fill fully before a venting
   one), then apply ``u_i`` and record the pressures at the control rate until they have
   crossed the range or a time limit passes; samples within ``settle_spools`` nominal
   spool settling time scales of the step are dropped (the spool is still moving);
3. the mass flow follows from the pressure rate with the piston held (polytropic chamber):

   .. math::

       \dot m = \frac{V}{n R T}\, \dot p,

   taken as a least-squares slope over short windows of the record (no differentiation
   of single noisy samples);
4. the flows are fitted, per valve, by the ISO 6358 structure with one fill and one vent
   conductance per test input and one critical pressure ratio ``b`` per valve:

   .. math::

       \dot m(u_i, p) = C_{f,i}\, \rho_0 \sqrt{T_0/T}\, p_S\, \psi(p / p_S)
                      - C_{v,i}\, \rho_0 \sqrt{T_0/T}\, p\, \psi(p_0 / p),\qquad
       \psi(r) = 1\ (r \le b),\ \sqrt{1 - \left(\tfrac{r - b}{1 - b}\right)^2}\ (r > b),

   ``C_f, C_v >= 0`` by non-negative least squares for every ``b`` of a grid, the ``b``
   with the smallest residual kept; then ``C_f`` is made non-decreasing and ``C_v``
   non-increasing in ``u`` (weighted isotonic regression), which makes the map monotone in
   ``u`` at every pressure; a tiny slope ``eps u`` makes it strictly monotone through the
   dead zone so that the inverse is unique (see :mod:`tumourmimic.control.valve_map`).

Because the volumes are the nominal ones, the identified flow is the flow "as the
controller's model sees it" (true flow times ``V_nominal / V_true``), which is exactly what
its inverse pressure dynamics need.
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np
from scipy.optimize import nnls

from tumourmimic.control.valve_map import ValveMap
from tumourmimic.errors import ControllerParameterError
from tumourmimic.rig.kinematics import t1_inverse
from tumourmimic.rig.params import N_VALVES, RigParams
from tumourmimic.rig.ports import (
    N_SENSORS,
    N_VALVE_INPUTS,
    SENSOR_ALPHA,
    SENSOR_BETA,
    SENSOR_PRESSURE0,
    SENSOR_X3,
)


class Plant(Protocol):
    """What identification (and any controller test bench) needs from a plant.

    The digital twin is adapted to it in :mod:`tumourmimic.experiment.closed_loop`; the real
    rig's I/O would be another implementation.
    """

    def reset(self) -> np.ndarray:
        """Bring the plant to its start state; return the sensor vector, shape (9,)."""
        ...

    def hold_pistons(self, hold: bool) -> None:
        """Block (True) or release (False) all three pistons where they are."""
        ...

    def advance(self, u6: np.ndarray, dt_s: float) -> np.ndarray:
        """Hold valve inputs ``u6`` (shape (6,)) for ``dt_s`` seconds; return the sensors."""
        ...


class RecordingPlant(Plant, Protocol):
    """A plant that can also record a held input in one call (optional, for speed).

    The digital twin does it in one compiled loop; a real rig whose real-time target can
    run a held-input record at the control rate (a usual commissioning routine) would
    too. Identification uses it when present (:func:`hold_inputs`), else
    :meth:`Plant.advance` sample by sample, with the same result.
    """

    def hold_inputs(self, u6: np.ndarray, dt_s: float, n_samples: int, *,
                    watch: tuple[int, ...] = (), span: float = math.inf,
                    after: int = 0) -> np.ndarray:
        """``n_samples`` :meth:`advance` calls with ``u6`` held; readings (M, 9).

        Stops after the first sample ``k > after`` at which every reading of ``watch``
        has moved at least ``span`` from the readings at the call.
        """
        ...


@dataclass(frozen=True)
class IdentificationSettings:
    """Settings of the blocked-piston experiment.

    Attributes
    ----------
    dt_s : float, s
        Sample time of the recording (the control rate).
    precondition_s : float, s
        Time at full opening that drives a chamber to the far end of the pressure range.
    max_sweep_s : float, s
        Longest record per test input (small openings fill slowly).
    settle_spools : float
        Samples within this many nominal spool settling time scales
        (:attr:`~tumourmimic.rig.params.ValveParams.spool_settle_scale_s`) after a step are
        dropped.
    range_fraction : float
        A sweep ends when the pressure has covered this fraction of ``[p_0, p_S]``.
    window : int
        Samples per slope window (fewer for fast sweeps, at least 4).
    n_pressure : int
        Rows of the map's uniform pressure grid over ``[p_0, p_S]``.
    inputs : tuple of float
        Positive test inputs; the grid is ``-inputs, 0, +inputs`` (denser near the
        nominal dead zone).
    b_grid : tuple of float
        Candidate critical pressure ratios.
    """

    dt_s: float = 1.0e-3
    precondition_s: float = 0.25
    max_sweep_s: float = 1.0
    settle_spools: float = 5.0
    range_fraction: float = 0.97
    window: int = 20
    n_pressure: int = 41
    inputs: tuple[float, ...] = (
        0.02, 0.04, 0.045, 0.05, 0.0525, 0.055, 0.0575, 0.06, 0.065, 0.07, 0.08, 0.09, 0.1,
        0.12, 0.14, 0.17, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6, 0.7, 0.85, 1.0,
    )
    b_grid: tuple[float, ...] = tuple(np.round(np.arange(0.10, 0.601, 0.01), 3))


@dataclass(frozen=True)
class SweepRecord:
    """Raw data of one test input: time, pressures and volumes (for inspection and tests).

    Attributes
    ----------
    u : float, test input
    t_s : ndarray, shape (N,), s, from the step
    p_pa : ndarray, shape (N, 6), Pa absolute, chamber pressures (order of the valves)
    """

    u: float
    t_s: np.ndarray
    p_pa: np.ndarray


@dataclass(frozen=True)
class IdentificationResult:
    """The fitted map and what it was fitted from.

    Attributes
    ----------
    valve_map : ValveMap
    c_fill, c_vent : ndarray, shape (6, N_u), m^3/(s Pa)
        Fitted (monotone) sonic conductances per valve and test input.
    b : ndarray, shape (6,)
        Fitted critical pressure ratios.
    residual_rms_kg_s : ndarray, shape (6,)
        RMS of the flow-equation residuals of the fit per valve.
    volumes_m3 : ndarray, shape (6,)
        Nominal chamber volumes at the held piston positions.
    sweeps : tuple of SweepRecord
    simulated_s : float, s
        Plant time the experiment took (sweeps and preconditioning).
    """

    valve_map: ValveMap
    c_fill: np.ndarray
    c_vent: np.ndarray
    b: np.ndarray
    residual_rms_kg_s: np.ndarray
    volumes_m3: np.ndarray
    sweeps: tuple[SweepRecord, ...]
    simulated_s: float = 0.0


def cylinder_positions_from_sensors(sensors: np.ndarray, nominal: RigParams) -> np.ndarray:
    """Cylinder positions ``x_C`` (m, shape (3,)) from the sensor vector: ``T1^-1``."""
    s = np.asarray(sensors, dtype=float)
    phi = np.array([s[SENSOR_ALPHA], s[SENSOR_BETA], 0.0])
    x = t1_inverse(phi, nominal.geometry)
    x[2] = s[SENSOR_X3]
    return x


def chamber_volumes(x_c: np.ndarray, nominal: RigParams) -> np.ndarray:
    """Nominal chamber volumes (m^3, shape (6,), valve order) at piston positions ``x_c``."""
    vol = np.empty(N_VALVES)
    for i, c in enumerate(nominal.cylinders):
        vol[2 * i] = c.dead_volume_a_m3 + c.area_a_m2 * x_c[i]
        vol[2 * i + 1] = c.dead_volume_b_m3 + c.area_b_m2 * (c.stroke_m - x_c[i])
    return vol


def psi(r: np.ndarray, b: float) -> np.ndarray:
    """ISO 6358 flow function ``psi(r)``: 1 for ``r <= b``, else the elliptic branch."""
    r = np.clip(np.asarray(r, dtype=float), 0.0, 1.0)
    y = (r - b) / (1.0 - b)
    return np.where(r <= b, 1.0, np.sqrt(np.clip(1.0 - y * y, 0.0, 1.0)))


def basis(p: np.ndarray, b: float, nominal: RigParams) -> tuple[np.ndarray, np.ndarray]:
    """Flow per unit conductance, filling and venting, at chamber pressure ``p``.

    Units kg/s per m^3/(s Pa).

    ``phi_f = rho_0 sqrt(T_0/T) p_S psi(p/p_S)``, ``phi_v = rho_0 sqrt(T_0/T) p psi(p_0/p)``.
    """
    pn = nominal.pneumatics
    k = pn.iso6358_reference_density_kg_m3 * math.sqrt(
        pn.iso6358_reference_temperature_k / pn.supply_temperature_k)
    p = np.asarray(p, dtype=float)
    p_s, p_0 = pn.supply_pressure_pa, pn.ambient_pressure_pa
    fill = k * p_s * psi(p / p_s, b) * (p < p_s)
    vent = k * p * psi(p_0 / np.maximum(p, 1.0), b) * (p > p_0)
    return fill, vent


def _isotonic(y: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted least-squares non-decreasing fit (pool adjacent violators)."""
    vals: list[float] = []
    wts: list[float] = []
    counts: list[int] = []
    for yi, wi in zip(y, w, strict=True):
        vals.append(float(yi))
        wts.append(float(wi))
        counts.append(1)
        while len(vals) > 1 and vals[-2] > vals[-1]:
            wsum = wts[-2] + wts[-1]
            v = (vals[-2] * wts[-2] + vals[-1] * wts[-1]) / wsum
            c = counts[-2] + counts[-1]
            del vals[-1], wts[-1], counts[-1]
            vals[-1], wts[-1], counts[-1] = v, wsum, c
    return np.repeat(vals, counts)


def _slopes(t: np.ndarray, p: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares slopes of ``p(t)`` over consecutive windows, and the window means."""
    n = t.size
    w = max(4, min(window, n // 6 if n >= 24 else 4))
    m = n // w
    if m == 0:
        return np.empty(0), np.empty(0)
    tt = t[:m * w].reshape(m, w)
    pp = p[:m * w].reshape(m, w)
    tc = tt - tt.mean(axis=1, keepdims=True)
    slope = (tc * (pp - pp.mean(axis=1, keepdims=True))).sum(axis=1) / (tc * tc).sum(axis=1)
    return slope, pp.mean(axis=1)


def _moved(p: np.ndarray, p_start: np.ndarray, span: float) -> bool:
    # every reading at least ``span`` from where it started (a NaN never has)
    return bool(np.all(np.abs(p - p_start) >= span))


def hold_inputs(plant: Plant, u6: np.ndarray, dt_s: float, n_samples: int,
                sensors: np.ndarray, *, watch: tuple[int, ...] = (), span: float = math.inf,
                after: int = 0) -> np.ndarray:
    """Hold ``u6`` for up to ``n_samples`` samples of ``dt_s``; the readings, shape (M, 9).

    Stops after the first sample ``k > after`` (0-based) at which every reading of
    ``watch`` (sensor indices) is at least ``span`` from its value in ``sensors`` (the
    readings before the first sample): ``|s_k[j] - s[j]| >= span``. A plant with a
    ``hold_inputs(u6, dt_s, n_samples, watch=, span=, after=)`` method (a
    :class:`RecordingPlant`, e.g. the twin in one compiled loop, or a rig whose real-time
    target records a held input) runs the whole hold in one call; any other plant is
    stepped sample by sample with :meth:`Plant.advance`. ``n_samples >= 1``.
    """
    batched = getattr(plant, "hold_inputs", None)
    if batched is not None:
        rows = np.asarray(batched(u6, dt_s, n_samples, watch=watch, span=span, after=after),
                          dtype=float)
        if rows.ndim != 2 or rows.shape[1] != N_SENSORS or not 1 <= rows.shape[0] <= n_samples:
            raise ControllerParameterError(
                f"the plant's hold_inputs returned shape {rows.shape}, expected (M, "
                f"{N_SENSORS}) with 1 <= M <= {n_samples}", source="identification")
        return rows
    start = np.asarray(sensors, dtype=float)[list(watch)]
    rows = []
    for k in range(n_samples):
        s = np.asarray(plant.advance(u6, dt_s), dtype=float).copy()
        rows.append(s)
        if watch and k > after and _moved(s[list(watch)], start, span):
            break
    return np.asarray(rows)


def run_sweeps(plant: Plant, nominal: RigParams,
               settings: IdentificationSettings) -> tuple[tuple[SweepRecord, ...], np.ndarray]:
    """Run the blocked-piston experiment (steps 1-2 of the module docstring).

    Returns
    -------
    sweeps : tuple of SweepRecord, one or two per test input (order of the input grid)
    volumes_m3 : ndarray, shape (6,), nominal chamber volumes at the held positions
    """
    dt = settings.dt_s
    sensors = np.asarray(plant.reset(), dtype=float)
    if sensors.shape != (N_SENSORS,):
        raise ControllerParameterError(f"the plant returned {sensors.shape} sensors, expected "
                                       f"({N_SENSORS},)", source="identification")
    plant.hold_pistons(True)
    volumes = chamber_volumes(cylinder_positions_from_sensors(sensors, nominal), nominal)
    pn = nominal.pneumatics
    p_0, p_s = pn.ambient_pressure_pa, pn.supply_pressure_pa
    span = settings.range_fraction * (p_s - p_0)
    tau = max(v.spool_settle_scale_s for v in nominal.valves)
    n_settle = math.ceil(settings.settle_spools * tau / dt)
    n_pre = math.ceil(settings.precondition_s / dt)
    n_max = math.ceil(settings.max_sweep_s / dt)
    pos = np.asarray(settings.inputs, dtype=float)
    grid = np.concatenate((-pos[::-1], [0.0], pos))
    sweeps = []
    pidx = slice(SENSOR_PRESSURE0, SENSOR_PRESSURE0 + N_VALVES)
    watch = tuple(range(SENSOR_PRESSURE0, SENSOR_PRESSURE0 + N_VALVES))
    for u in grid:
        # Primary sweep from the far end of the range; a slow input (small opening, dead
        # zone, leakage) that does not cross the range gets a second sweep from the other
        # end, so that its fill and vent conductances are both seen over the whole range.
        starts = (u >= 0.0, u < 0.0)
        for n_sweep, start_low in enumerate(starts):
            u_pre = np.full(N_VALVE_INPUTS, -1.0 if start_low else 1.0)
            sensors = hold_inputs(plant, u_pre, dt, n_pre, sensors)[-1]
            u6 = np.full(N_VALVE_INPUTS, float(u))
            record = hold_inputs(plant, u6, dt, n_max, sensors, watch=watch, span=span,
                                 after=n_settle)
            p_start = np.asarray(sensors[pidx], dtype=float)
            crossed = _moved(record[-1, pidx], p_start, span) and record.shape[0] - 1 > n_settle
            sensors = record[-1]
            p_rec = np.vstack((p_start, record[:, pidx]))
            t_rec = np.arange(p_rec.shape[0]) * dt
            sweeps.append(SweepRecord(u=float(u), t_s=t_rec, p_pa=p_rec))
            if crossed or n_sweep == 1:
                break
    plant.hold_pistons(False)
    return tuple(sweeps), volumes


def fit_valve_map(sweeps: tuple[SweepRecord, ...], volumes_m3: np.ndarray,
                  nominal: RigParams, settings: IdentificationSettings,
                  info: dict[str, str] | None = None) -> IdentificationResult:
    """Fit the ISO 6358 structure to the sweeps (steps 3-4 of the module docstring)."""
    pn = nominal.pneumatics
    n_rt = pn.polytropic_exponent * pn.gas_constant_j_kg_k * pn.supply_temperature_k
    tau = max(v.spool_settle_scale_s for v in nominal.valves)
    p_0, p_s = pn.ambient_pressure_pa, pn.supply_pressure_pa
    u_grid = np.unique([s.u for s in sweeps])
    nu = u_grid.size
    c_fill = np.zeros((N_VALVES, nu))
    c_vent = np.zeros((N_VALVES, nu))
    b_fit = np.zeros(N_VALVES)
    resid = np.zeros(N_VALVES)
    # Flow equations per valve and test input: (mdot, mean pressure); the slope windows are
    # cut after the spool has settled and before the pressure sits against the range's end.
    data: list[list[tuple[np.ndarray, np.ndarray]]] = []
    for k in range(N_VALVES):
        per_input = []
        for u in u_grid:
            mdots, pmeans = [], []
            for s in sweeps:
                if s.u != u:
                    continue
                keep = s.t_s >= settings.settle_spools * tau
                p = s.p_pa[keep, k]
                t = s.t_s[keep]
                inside = (p > p_0 + 2e3) & (p < p_s - 2e3)
                slope, p_mean = _slopes(t[inside], p[inside], settings.window)
                mdots.append(volumes_m3[k] / n_rt * slope)
                pmeans.append(p_mean)
            per_input.append((np.concatenate(mdots), np.concatenate(pmeans)))
        data.append(per_input)

    for k in range(N_VALVES):
        best = (math.inf, 0.0, None, None)
        # The basis is elementwise in p: one call per b over every input's windows.
        p_all = np.concatenate([p_mean for _, p_mean in data[k]])
        ends = np.cumsum([p_mean.size for _, p_mean in data[k]])
        for b in settings.b_grid:
            f_all, v_all = basis(p_all, b, nominal)
            cf = np.zeros(nu)
            cv = np.zeros(nu)
            sse = 0.0
            for i, (mdot, _) in enumerate(data[k]):
                if mdot.size == 0:
                    continue
                design = np.empty((mdot.size, 2))
                design[:, 0] = f_all[ends[i] - mdot.size:ends[i]]
                design[:, 1] = -v_all[ends[i] - mdot.size:ends[i]]
                sol, rnorm = nnls(design, mdot)
                cf[i], cv[i] = sol
                sse += rnorm**2
            if sse < best[0]:
                best = (sse, b, cf, cv)
        sse, b, cf, cv = best
        weights = np.array([max(1, d[0].size) for d in data[k]], dtype=float)
        empty = np.array([d[0].size == 0 for d in data[k]])
        if np.any(empty):
            # A sweep without usable windows (it crossed the range within the spool's
            # settling): borrow the neighbour's conductance with zero weight.
            idx = np.flatnonzero(~empty)
            cf = np.interp(np.arange(nu), idx, cf[idx])
            cv = np.interp(np.arange(nu), idx, cv[idx])
            weights[empty] = 1e-9
        c_fill[k] = _isotonic(cf, weights)
        c_vent[k] = -_isotonic(-cv, weights)
        b_fit[k] = b
        n_eq = sum(d[0].size for d in data[k])
        resid[k] = math.sqrt(sse / max(n_eq, 1))

    p_grid = np.linspace(p_0, p_s, settings.n_pressure)
    flow = np.empty((N_VALVES, p_grid.size, nu))
    for k in range(N_VALVES):
        f, v = basis(p_grid, b_fit[k], nominal)
        flow[k] = np.outer(f, c_fill[k]) - np.outer(v, c_vent[k])
    # Strict monotonicity in u (unique inverse) through the flat dead zone: eps is a
    # millionth of the largest flow per unit input, far below the leakage flows.
    eps = 1e-6 * float(np.max(np.abs(flow)))
    flow += eps * u_grid[None, None, :]
    meta = {
        "identified_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "nominal_rig": nominal.name,
        "method": "blocked-piston pressure sweeps, ISO 6358 fit (nominal volumes)",
        "critical_pressure_ratio": " ".join(f"{x:.3f}" for x in b_fit),
        "residual_rms_kg_s": " ".join(f"{x:.3e}" for x in resid),
        "volumes_m3": " ".join(f"{x:.4e}" for x in volumes_m3),
    }
    meta.update(info or {})
    vmap = ValveMap(u_grid, p_grid, flow, meta)
    return IdentificationResult(vmap, c_fill, c_vent, b_fit, resid, volumes_m3, sweeps)


def identify_valves(plant: Plant, nominal: RigParams,
                    settings: IdentificationSettings | None = None,
                    info: dict[str, str] | None = None) -> IdentificationResult:
    """Run the blocked-piston experiment on ``plant`` and fit the six valve maps.

    Parameters
    ----------
    plant : Plant
        The twin (through its adapter) or the real rig.
    nominal : RigParams
        The controller's nominal rig: volumes, areas, supply, ambient, temperature.
    settings : IdentificationSettings, optional
    info : dict, optional
        Extra provenance written into the map file.

    Returns
    -------
    IdentificationResult
        ``.valve_map`` is what the controller loads.
    """
    settings = settings or IdentificationSettings()
    sweeps, volumes = run_sweeps(plant, nominal, settings)
    result = fit_valve_map(sweeps, volumes, nominal, settings, info)
    simulated = sum(float(s.t_s[-1]) + settings.precondition_s for s in sweeps)
    return replace(result, simulated_s=simulated)


def nominal_valve_map(nominal: RigParams, settings: IdentificationSettings | None = None
                      ) -> ValveMap:
    """The datasheet map (no experiment): nominal conductance, dead zone, leakage and ``b``.

    What a controller would use before identification; the identified map replaces it.
    """
    settings = settings or IdentificationSettings()
    pos = np.asarray(settings.inputs, dtype=float)
    u_grid = np.concatenate((-pos[::-1], [0.0], pos))
    pn = nominal.pneumatics
    p_grid = np.linspace(pn.ambient_pressure_pa, pn.supply_pressure_pa, settings.n_pressure)
    flow = np.empty((N_VALVES, p_grid.size, u_grid.size))
    for k, v in enumerate(nominal.valves):
        opening = np.clip((np.abs(u_grid) - v.dead_zone) / (1.0 - v.dead_zone), 0.0, 1.0)
        cmax = v.sonic_conductance_max_m3_s_pa
        cf = cmax * (np.where(u_grid > 0, opening, 0.0) + v.leakage_fraction)
        cv = cmax * (np.where(u_grid < 0, opening, 0.0) + v.leakage_fraction)
        f, vent = basis(p_grid, v.critical_pressure_ratio, nominal)
        flow[k] = np.outer(f, cf) - np.outer(vent, cv)
    eps = 1e-6 * float(np.max(np.abs(flow)))
    flow += eps * u_grid[None, None, :]
    return ValveMap(u_grid, p_grid, flow, {"method": "nominal datasheet values",
                                           "nominal_rig": nominal.name})
