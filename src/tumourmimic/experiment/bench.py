r"""Speed benchmark: the compiled closed loop, a scipy baseline, the controller, start-up.

:func:`run_bench` measures, in one process pinned to ONE core (:func:`pin_to_one_core`):

1. ``realtime_factor``: the whole run as ``tumourmimic run`` does it (twin at its default
   0.1 ms RK4 step, cascaded controller, heuristic ILC, default Seppenwoolde motion,
   ``trials`` periods plus lead-in and lead-out), simulated seconds per wall second, by
   :func:`~tumourmimic.experiment.runner.run_experiment` with a valve map identified once
   up front (the identification is commissioning, timed apart as ``identification_s``).
   A warm-up run first; its extra time over a warm run is ``compile_s``. The compiled loop
   alone over the same reference, without ILC, gives ``loop_realtime_factor``; the gap
   between the two is the runner's per-trial Python work (``runner_overhead_ms_per_trial``).
2. ``scipy_speedup``: the same closed loop written as a user without the compiled twin
   would write it (:func:`scipy_closed_loop`): per 1 ms sample the compiled controller
   kernel called from Python, then ``scipy.integrate.solve_ivp`` (RK45, ``rtol`` 1e-6,
   ``atol`` = rtol times a typical magnitude of each state, :data:`STATE_SCALE`) on the
   numpy right-hand side :func:`~tumourmimic.twin.model.state_derivative` with the valve
   inputs held, and the readings from the twin's sensor kernel with the same noise
   sequence. Ratio of wall time per simulated second against
   :class:`~tumourmimic.experiment.closed_loop.ClosedLoop` over the same horizon and
   reference (the lead-in of the default run).
   ``position_difference_um``: largest difference of the true cylinder positions of the
   two loops over the first second (:data:`ACCURACY_WINDOW_S`), with the sensors'
   quantisation switched off in both (noise on, same sequence): a quantised reading is a
   discontinuous function of the state, so a sub-micrometre difference that moves one
   encoder count across a threshold parts the loops by about a count
   (``position_difference_quantised_um`` shows that case). Later the closed loop's
   stick-slip amplifies every difference: over the whole horizon the compiled loop at
   0.1 ms and at 0.05 ms part as far as scipy and the compiled loop do
   (``compiled_step_halving_um`` next to ``position_difference_horizon_um``).
3. ``controller_step_us``: one 1 kHz step of the cascaded controller for all three axes,
   the kernel called from a compiled loop over recorded readings and references of the
   closed loop; the same loop around a kernel that does nothing
   (``controller_loop_overhead_us``) is subtracted.
4. ``cold_start_s`` / ``warm_start_s``: wall time of ``tumourmimic run --trials N`` in a
   subprocess (identification included) with an empty numba cache (``NUMBA_CACHE_DIR`` a
   fresh temporary directory), then again with that cache warm.

Every figure is the median of ``repeats`` measurements. It is a benchmark, not a test:
nothing here fails on a slow machine; :data:`TARGETS` only labels the figures.
"""

from __future__ import annotations

import math
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numba as nb
import numpy as np

#: Targets on the 2-core reference machine: key -> (comparison, value).
TARGETS: dict[str, tuple[str, float]] = {
    "realtime_factor": (">=", 150.0),
    "scipy_speedup": (">=", 50.0),
    "controller_step_us": ("<=", 20.0),
    "warm_start_s": ("<=", 5.0),
}

#: Typical magnitude of each twin state (layout of :mod:`tumourmimic.twin._kernels`:
#: X m, V m/s, Z m, P_A Pa, P_B Pa, M_A kg, M_B kg, SPOOL_A, SPOOL_B, SPOOL_VA 1/s,
#: SPOOL_VB 1/s); the scipy
#: baseline's absolute tolerance is ``rtol`` times these, so every state is held to about
#: the same relative accuracy (a chamber holds some 1e-8 kg of air, a bristle deflects
#: some 1e-5 m).
STATE_SCALE = (1e-2, 1e-2, 1e-5, 1e5, 1e5, 1e-8, 1e-8, 1.0, 1.0, 1e2, 1e2)

#: s, stretch at the start of the scipy comparison over which the position difference
#: counts: before the closed loop's stick-slip amplifies the integrators' differences.
ACCURACY_WINDOW_S = 1.0

#: Environment that keeps numba, OpenMP and BLAS to one thread in the subprocesses.
SINGLE_THREAD_ENV = {
    "NUMBA_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
}

Progress = Callable[[str], None]


@dataclass(frozen=True)
class BenchSettings:
    """What :func:`run_bench` measures and for how long.

    Attributes
    ----------
    repeats : int, every figure is the median of this many measurements
    trials : int, ILC trials of the real-time run (plus lead-in and lead-out)
    scipy_horizon_s : float, s, horizon of the scipy-versus-compiled comparison
    rtol : float, relative tolerance of the scipy baseline
    controller_steps : int, controller steps per timing
    start_trials : int, ``--trials`` of the start-up runs
    cold_start : bool, measure the cold start (a full compilation per repeat, some 20 s)
    seed : int, mismatch and sensor-noise seed
    """

    repeats: int = 3
    trials: int = 10
    scipy_horizon_s: float = 3.0
    rtol: float = 1e-6
    controller_steps: int = 200_000
    start_trials: int = 10
    cold_start: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        if self.repeats < 1 or self.trials < 1 or self.start_trials < 1:
            raise ValueError("repeats, trials and start_trials must be >= 1")
        if not (self.scipy_horizon_s > 0.0 and self.rtol > 0.0 and self.controller_steps > 0):
            raise ValueError("scipy_horizon_s, rtol and controller_steps must be > 0")

    @classmethod
    def quick(cls, repeats: int = 1) -> BenchSettings:
        """Short horizons, no cold start (for tests and a first look)."""
        return cls(repeats=repeats, trials=2, scipy_horizon_s=0.25, controller_steps=20_000,
                   start_trials=1, cold_start=False)


# ====================================================================== environment


def pin_to_one_core() -> tuple[int | None, set[int] | None]:
    """Restrict this process (and the subprocesses it starts) to one CPU.

    Returns
    -------
    cpu : int or None
        The CPU, None where the platform cannot pin (then only the thread environment
        variables hold the work to one thread).
    previous : set of int or None
        The affinity before, for :func:`restore_affinity`.
    """
    if not hasattr(os, "sched_setaffinity"):
        return None, None
    previous = set(os.sched_getaffinity(0))
    cpu = least_busy_cpu(previous)
    os.sched_setaffinity(0, {cpu})
    return cpu, previous


def _cpu_busy_ticks() -> dict[int, tuple[int, int]]:
    # /proc/stat per CPU: user nice system idle iowait irq softirq steal ...
    out: dict[int, tuple[int, int]] = {}
    with open("/proc/stat", encoding="ascii") as handle:
        for line in handle:
            name, *fields = line.split()
            if name.startswith("cpu") and name[3:].isdigit():
                ticks = [int(f) for f in fields[:8]]
                idle = ticks[3] + ticks[4]
                out[int(name[3:])] = (sum(ticks) - idle, sum(ticks))
    return out


def least_busy_cpu(cpus: set[int], sample_s: float = 0.3) -> int:
    """The CPU of ``cpus`` that other processes used least over ``sample_s`` (Linux).

    On a shared machine this keeps the benchmark off the core another job keeps busy;
    elsewhere (no ``/proc/stat``) the lowest-numbered CPU.
    """
    try:
        before = _cpu_busy_ticks()
        time.sleep(sample_s)
        after = _cpu_busy_ticks()
    except OSError:
        return min(cpus)

    def busy(cpu: int) -> float:
        if cpu not in before or cpu not in after:
            return math.inf
        total = after[cpu][1] - before[cpu][1]
        return (after[cpu][0] - before[cpu][0]) / total if total > 0 else 0.0

    return min(sorted(cpus), key=busy)


def restore_affinity(previous: set[int] | None) -> None:
    """Undo :func:`pin_to_one_core`."""
    if previous is not None and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, previous)


def machine_info() -> dict[str, Any]:
    """CPU, core count, load and library versions, for the report."""
    import scipy

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as handle:
            for line in handle:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    info: dict[str, Any] = {
        "cpu": cpu,
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "numba": nb.__version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "platform": platform.platform(),
        "numba_num_threads": nb.config.NUMBA_NUM_THREADS,
    }
    if hasattr(os, "getloadavg"):
        info["load_average_1min"] = round(os.getloadavg()[0], 2)
    if hasattr(os, "sched_getaffinity"):
        info["cpu_affinity"] = sorted(os.sched_getaffinity(0))
    return info


def _median(values: list[float]) -> float:
    return float(statistics.median(values))


# ====================================================================== set-up


@dataclass
class BenchSetup:
    """The rig, controller settings, valve map and schedule every measurement shares."""

    nominal: Any
    true_rig: Any
    params: Any
    valve_map: Any
    motion: Any
    identification_s: float


def make_setup(seed: int = 0) -> BenchSetup:
    """Default rig with mismatch, shipped controller settings, valves identified on the twin."""
    from tumourmimic.control.parameters import load_controller_params
    from tumourmimic.experiment.closed_loop import identify_on_twin
    from tumourmimic.motion import make_model
    from tumourmimic.rig import load_rig
    from tumourmimic.rig.mismatch import ParameterMismatch, apply_mismatch

    nominal = load_rig()
    true_rig = apply_mismatch(nominal, ParameterMismatch(), seed)
    t0 = time.perf_counter()
    valve_map = identify_on_twin(true_rig, nominal, seed=seed).valve_map
    ident_s = time.perf_counter() - t0
    return BenchSetup(nominal, true_rig, load_controller_params(), valve_map,
                      make_model("seppenwoolde"), ident_s)


def reference_flag(setup: BenchSetup, horizon_s: float) -> np.ndarray:
    """Cylinder reference flag (4, N, 3) of the first ``horizon_s`` of the default run."""
    from tumourmimic.experiment.schedule import Schedule
    from tumourmimic.rig import kinematics

    rate = setup.params.rates.control_rate_hz
    n = round(horizon_s * rate)
    period = setup.motion.period_s or horizon_s
    schedule = Schedule(setup.motion, rate, max(1, math.ceil(horizon_s / period)))
    pieces = [schedule.lead_in().flag_mm]
    j = 1
    while sum(p.shape[1] for p in pieces) < n:
        pieces.append(schedule.trial(j).flag_mm)
        j += 1
    flag_mm = np.concatenate(pieces, axis=1)[:, :n]
    return kinematics.cylinder_flag_from_end_effector(flag_mm * 1e-3, setup.nominal.geometry)


def _controller(setup: BenchSetup) -> Any:
    from tumourmimic.experiment.closed_loop import make_controller

    return make_controller("cascaded", setup.nominal, setup.params, setup.valve_map)


# ====================================================================== 1. real-time factor


def measure_realtime(setup: BenchSetup, settings: BenchSettings,
                     progress: Progress | None = None) -> dict[str, Any]:
    """Real-time factor of the whole run (ILC on) and of the compiled loop alone.

    Returns
    -------
    dict
        ``realtime_factor`` (and ``realtime_factor_cpu``, in CPU time), ``simulated_s``,
        ``run_wall_s``, ``compile_s``, ``compile_cache_hit``, ``loop_realtime_factor``,
        ``runner_overhead_ms_per_trial``.
    """
    from tumourmimic.experiment import closed_loop
    from tumourmimic.experiment.closed_loop import ClosedLoop
    from tumourmimic.experiment.runner import RunSettings, run_experiment

    base = RunSettings(controller="cascaded", ilc="heuristic", trials=settings.trials,
                       seed=settings.seed, controller_params=setup.params,
                       valve_map=setup.valve_map, record=False)
    warm = replace(base, trials=2)
    t0 = time.perf_counter()
    run_experiment(setup.motion, setup.nominal, warm)
    first_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    run_experiment(setup.motion, setup.nominal, warm)
    second_s = time.perf_counter() - t0
    kernel = getattr(closed_loop, "_run", None)
    hits = sum(kernel.stats.cache_hits.values()) if hasattr(kernel, "stats") else 0

    walls: list[float] = []
    cpus: list[float] = []
    simulated = 0.0
    for r in range(settings.repeats):
        if progress:
            progress(f"closed loop with ILC, run {r + 1}/{settings.repeats}")
        t0 = time.perf_counter()
        c0 = time.process_time()
        result = run_experiment(setup.motion, setup.nominal, base)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        simulated = result.simulated_s
    wall = _median(walls)

    # The compiled loop alone over the whole run's reference (no ILC, no runner).
    ref = reference_flag(setup, simulated)
    loop_walls: list[float] = []
    for _ in range(settings.repeats):
        loop = ClosedLoop(setup.true_rig, _controller(setup), seed=settings.seed)
        t0 = time.perf_counter()
        loop.run(ref)
        loop_walls.append(time.perf_counter() - t0)
    loop_wall = _median(loop_walls)
    pieces = settings.trials + 2
    return {
        "realtime_factor": simulated / wall,
        # CPU time instead of wall time: what the code costs on this core, whatever else
        # the machine runs (equal to the wall-time figure on an idle machine).
        "realtime_factor_cpu": simulated / _median(cpus),
        "simulated_s": simulated,
        "run_wall_s": wall,
        "compile_s": max(0.0, first_s - second_s),
        "compile_cache_hit": hits > 0,
        "loop_realtime_factor": simulated / loop_wall,
        "runner_overhead_ms_per_trial": max(0.0, wall - loop_wall) / pieces * 1e3,
    }


# ====================================================================== 2. scipy baseline


@dataclass(frozen=True)
class ScipyLoopResult:
    """The scipy closed loop's record.

    Attributes
    ----------
    x_true : (N, 3), m, true cylinder positions at the control samples
    sensors : (N, 9), the readings the controller got
    wall_s : float, s
    rhs_evaluations : int, calls of the numpy right-hand side
    """

    x_true: np.ndarray
    sensors: np.ndarray
    wall_s: float
    rhs_evaluations: int


def scipy_closed_loop(true_rig: Any, controller: Any, ref_flag: np.ndarray,
                      noise: np.ndarray, *, rtol: float = 1e-6) -> ScipyLoopResult:
    """The closed loop as a user without the compiled twin would write it.

    Per control sample ``k``: the compiled controller kernel on the readings, then
    ``solve_ivp`` (RK45) of :func:`~tumourmimic.twin.model.state_derivative` over
    ``[t_k, t_k+1]`` with the valve inputs held, then the readings of the new state from
    the twin's sensor kernel. Same order, start state and noise rows as
    :class:`~tumourmimic.experiment.closed_loop.ClosedLoop`.

    Parameters
    ----------
    true_rig : RigParams, the twin's true rig
    controller : CascadedController or PIDController, reset here
    ref_flag : ndarray, shape (4, N, 3), cylinder reference flag, m and derivatives
    noise : ndarray, shape (N + 1, 7), standard-normal rows of the readings
    rtol : float, relative tolerance; ``atol`` is ``rtol`` times :data:`STATE_SCALE`
    """
    from scipy.integrate import solve_ivp

    from tumourmimic.control.cascaded import N_DIAG
    from tumourmimic.rig.params import N_CYLINDERS
    from tumourmimic.rig.ports import N_SENSORS, N_VALVE_INPUTS
    from tumourmimic.twin import _kernels as tk
    from tumourmimic.twin.model import equilibrium_state, state_derivative

    c = controller
    dt = float(c.dt_s)
    ref_k = np.ascontiguousarray(np.asarray(ref_flag, dtype=np.float64).transpose(1, 0, 2))
    n = ref_k.shape[0]
    packed = tk.pack_params(true_rig)
    shape = (N_CYLINDERS, tk.NSTATE)
    atol = np.tile(rtol * np.asarray(STATE_SCALE), N_CYLINDERS)
    y = equilibrium_state(true_rig).ravel().copy()
    sensors = np.empty(N_SENSORS)
    u = np.zeros(N_VALVE_INPUTS)
    diag = np.zeros(N_DIAG)
    x_true = np.empty((n, N_CYLINDERS))
    readings = np.empty((n, N_SENSORS))
    evaluations = 0

    def rhs(_t: float, state: np.ndarray, u_held: np.ndarray) -> np.ndarray:
        nonlocal evaluations
        evaluations += 1
        return state_derivative(state.reshape(shape), u_held, true_rig).ravel()

    t0 = time.perf_counter()
    tk.read_sensors(y.reshape(shape), packed, noise[0], sensors)
    c.reset_kernel(c.state, c.param_vector, c.table, sensors)
    for k in range(n):
        x_true[k] = y[tk.X::tk.NSTATE]
        readings[k] = sensors
        c.kernel(c.state, c.param_vector, c.table, sensors, ref_k[k], u, diag)
        sol = solve_ivp(rhs, (k * dt, (k + 1) * dt), y, method="RK45", rtol=rtol, atol=atol,
                        args=(u.copy(),))
        y = np.ascontiguousarray(sol.y[:, -1])
        tk.read_sensors(y.reshape(shape), packed, noise[k + 1], sensors)
    wall = time.perf_counter() - t0
    return ScipyLoopResult(x_true, readings, wall, evaluations)


def closed_loop_noise(setup: BenchSetup, n: int, seed: int) -> np.ndarray:
    """The noise rows (N + 1, 7) a fresh ``ClosedLoop(..., seed=seed)`` uses for ``run``.

    Drawn by a second loop of the same seed, so that the scipy loop reads its sensors with
    exactly the compiled loop's noise.
    """
    from tumourmimic.experiment.closed_loop import ClosedLoop

    shadow = ClosedLoop(setup.true_rig, _controller(setup), seed=seed)
    noise = np.empty((n + 1, 7))
    noise[0] = shadow._pending_noise
    noise[1:] = shadow._noise(n)
    return noise


def unquantised(rig: Any) -> Any:
    """``rig`` with ideal-resolution sensors (noise kept): readings continuous in the state."""
    sensors = replace(rig.sensors, encoder_counts_per_rev=2**40, position_resolution_m=0.0,
                      pressure_resolution_pa=0.0)
    return replace(rig, sensors=sensors)


def _max_difference_um(a: np.ndarray, b: np.ndarray, rows: int | None = None) -> float:
    return float(np.max(np.abs(a[:rows] - b[:rows]))) * 1e6


def measure_scipy(setup: BenchSetup, settings: BenchSettings,
                  progress: Progress | None = None) -> tuple[dict[str, Any], ScipyLoopResult,
                                                             np.ndarray]:
    """scipy baseline against the compiled loop: speed ratio and position differences.

    The position differences are taken over the first :data:`ACCURACY_WINDOW_S` of the
    horizon (``position_difference_um``: ideal-resolution sensors;
    ``position_difference_quantised_um``: the shipped ones) and, shipped sensors, over the
    whole horizon (``position_difference_horizon_um``), next to the compiled loop's own
    difference between its 0.1 ms step and half of it (``compiled_step_halving_um``). Past
    the first second the closed loop's stick-slip amplifies any difference, however small:
    the two compiled step sizes then part as far as scipy and the compiled loop do.

    Returns
    -------
    figures : dict
    scipy_result : ScipyLoopResult of the shipped rig (its readings feed the controller
        timing)
    ref_flag : ndarray (4, N, 3), the reference used
    """
    from tumourmimic.experiment.closed_loop import ClosedLoop
    from tumourmimic.twin.plant import DEFAULT_STEP_S

    horizon = settings.scipy_horizon_s
    dt = 1.0 / setup.params.rates.control_rate_hz
    ref = reference_flag(setup, horizon)
    n = ref.shape[1]
    window = min(n, round(ACCURACY_WINDOW_S / dt))
    noise = closed_loop_noise(setup, n, settings.seed)
    scipy_walls: list[float] = []
    result: ScipyLoopResult | None = None
    for r in range(settings.repeats):
        if progress:
            progress(f"scipy closed loop, run {r + 1}/{settings.repeats}")
        result = scipy_closed_loop(setup.true_rig, _controller(setup), ref, noise,
                                   rtol=settings.rtol)
        scipy_walls.append(result.wall_s)
    assert result is not None
    compiled_walls: list[float] = []
    compiled = None
    for _ in range(max(3, settings.repeats)):
        loop = ClosedLoop(setup.true_rig, _controller(setup), seed=settings.seed)
        t0 = time.perf_counter()
        compiled = loop.run(ref)
        compiled_walls.append(time.perf_counter() - t0)
    assert compiled is not None
    fine = ClosedLoop(setup.true_rig, _controller(setup), seed=settings.seed,
                      step_s=0.5 * DEFAULT_STEP_S).run(ref)

    if progress:
        progress("scipy closed loop, ideal-resolution sensors")
    ideal_rig = unquantised(setup.true_rig)
    ideal = replace(setup, true_rig=ideal_rig)
    ideal_scipy = scipy_closed_loop(ideal_rig, _controller(ideal), ref[:, :window], noise,
                                    rtol=settings.rtol)
    ideal_compiled = ClosedLoop(ideal_rig, _controller(ideal), seed=settings.seed).run(
        ref[:, :window])

    scipy_per_s = _median(scipy_walls) / horizon
    compiled_per_s = _median(compiled_walls) / horizon
    return {
        "scipy_speedup": scipy_per_s / compiled_per_s,
        "scipy_wall_s_per_sim_s": scipy_per_s,
        "compiled_wall_s_per_sim_s": compiled_per_s,
        "scipy_rhs_evaluations_per_ms": result.rhs_evaluations / n,
        "compiled_rhs_evaluations_per_ms": 4 * round(dt / DEFAULT_STEP_S),
        "scipy_horizon_s": horizon,
        "scipy_method": f"RK45, rtol {settings.rtol:g}, atol rtol * {list(STATE_SCALE)} "
                        "(X, V, Z, P_A, P_B, M_A, M_B, SPOOL_A, SPOOL_B, SPOOL_VA, "
                        "SPOOL_VB per cylinder)",
        "accuracy_window_s": window * dt,
        "position_difference_um": _max_difference_um(ideal_scipy.x_true, ideal_compiled.x_true),
        "position_difference_quantised_um": _max_difference_um(result.x_true,
                                                               compiled.x_true, window),
        "position_difference_horizon_um": _max_difference_um(result.x_true, compiled.x_true),
        "compiled_step_halving_um": _max_difference_um(fine.x_true, compiled.x_true),
    }, result, ref


# ====================================================================== 3. controller step


@nb.njit(cache=True)
def _noop_step(state, params, table, sensors, ref, u_out, diag):  # pragma: no cover
    # Same signature as the controller kernels, no work: the timing loop's own cost.
    u_out[0] = sensors[0]


# Not cached: it takes the kernel as a first-class function argument, and numba's cache
# cannot key such a signature reliably (a stale entry fails with "underlying object has
# vanished"); compiling it costs well under a second.
@nb.njit(cache=False)
def _step_loop(step, state, state0, params, table, sensors, ref, u_out, diag, n_steps):
    # ``n_steps`` controller steps over the recorded readings and references, restarting
    # from ``state0`` whenever the record wraps around. Returns a checksum.
    m = sensors.shape[0]
    total = 0.0
    j = m
    for _ in range(n_steps):
        if j == m:
            state[:] = state0
            j = 0
        step(state, params, table, sensors[j], ref[j], u_out, diag)
        total += u_out[0]
        j += 1
    return total


def measure_controller(setup: BenchSetup, settings: BenchSettings, sensors: np.ndarray,
                       ref_flag: np.ndarray) -> dict[str, Any]:
    """Cost of one cascaded step for all three axes, µs, loop overhead subtracted.

    Parameters
    ----------
    sensors : (N, 9) readings recorded in a closed loop
    ref_flag : (4, N, 3) the references of those samples
    """
    from tumourmimic.control.cascaded import N_DIAG
    from tumourmimic.rig.ports import N_VALVE_INPUTS

    c = _controller(setup)
    ref_k = np.ascontiguousarray(np.asarray(ref_flag, dtype=np.float64).transpose(1, 0, 2))
    readings = np.ascontiguousarray(sensors, dtype=np.float64)
    c.reset_kernel(c.state, c.param_vector, c.table, readings[0])
    state0 = c.state.copy()
    u = np.zeros(N_VALVE_INPUTS)
    diag = np.zeros(N_DIAG)
    n = settings.controller_steps

    def timed(kernel: Any) -> tuple[float, float]:
        # (wall, CPU) µs per step, medians
        _step_loop(kernel, c.state, state0, c.param_vector, c.table, readings, ref_k, u, diag,
                   min(n, 100))
        walls, cpus = [], []
        for _ in range(max(3, settings.repeats)):
            t0 = time.perf_counter()
            c0 = time.thread_time()
            _step_loop(kernel, c.state, state0, c.param_vector, c.table, readings, ref_k, u,
                       diag, n)
            cpus.append((time.thread_time() - c0) / n * 1e6)
            walls.append((time.perf_counter() - t0) / n * 1e6)
        return _median(walls), _median(cpus)

    raw, raw_cpu = timed(c.kernel)
    overhead, overhead_cpu = timed(_noop_step)
    return {
        "controller_step_us": max(raw - overhead, 0.0),
        "controller_step_cpu_us": max(raw_cpu - overhead_cpu, 0.0),
        "controller_step_raw_us": raw,
        "controller_loop_overhead_us": overhead,
        "controller_steps_timed": n,
    }


# ====================================================================== 4. start-up


def _cli_command(trials: int) -> list[str]:
    return [sys.executable, "-c", "from tumourmimic.cli import main; main()", "run",
            "--trials", str(trials), "--json"]


def _timed_subprocess(cmd: list[str], env: dict[str, str]) -> float:
    t0 = time.perf_counter()
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd[3:])} failed ({done.returncode}): "
                           f"{done.stderr.strip()[-400:]}")
    return wall


def measure_start(settings: BenchSettings, progress: Progress | None = None) -> dict[str, Any]:
    """Wall time of ``tumourmimic run --trials N`` in a subprocess, cold and warm cache.

    Each repeat gets a fresh empty ``NUMBA_CACHE_DIR`` (cold: everything compiles), then
    runs again on it (warm). Without ``cold_start`` only the warm case is measured, on the
    numba cache this process uses (warmed by the measurements before).
    """
    env = {**os.environ, **SINGLE_THREAD_ENV}
    cmd = _cli_command(settings.start_trials)
    cold: list[float] = []
    warm: list[float] = []
    for r in range(settings.repeats):
        if settings.cold_start:
            cache = tempfile.mkdtemp(prefix="tumourmimic-numba-cache-")
            try:
                run_env = {**env, "NUMBA_CACHE_DIR": cache}
                if progress:
                    progress(f"cold start, run {r + 1}/{settings.repeats}")
                cold.append(_timed_subprocess(cmd, run_env))
                if progress:
                    progress(f"warm start, run {r + 1}/{settings.repeats}")
                warm.append(_timed_subprocess(cmd, run_env))
            finally:
                shutil.rmtree(cache, ignore_errors=True)
        else:
            if progress:
                progress(f"warm start, run {r + 1}/{settings.repeats}")
            warm.append(_timed_subprocess(cmd, env))
    import_s = _median([_timed_subprocess([sys.executable, "-c", "import tumourmimic.cli"],
                                          env) for _ in range(3)])
    bare_s = _median([_timed_subprocess([sys.executable, "-c", "pass"], env)
                      for _ in range(3)])
    return {
        "cold_start_s": _median(cold) if cold else None,
        "warm_start_s": _median(warm),
        "start_trials": settings.start_trials,
        "cli_import_s": max(0.0, import_s - bare_s),
    }


# ====================================================================== the whole benchmark


def run_bench(settings: BenchSettings | None = None,
              progress: Progress | None = None) -> dict[str, Any]:
    """Every measurement of the module docstring; a JSON-ready dict.

    The target keys (``realtime_factor``, ``scipy_speedup``, ``controller_step_us``,
    ``cold_start_s``, ``warm_start_s``, ``position_difference_um``) come first; the rest
    explains them. ``cold_start_s`` is None when the cold start was skipped.
    """
    settings = settings or BenchSettings()
    cpu, previous = pin_to_one_core()
    try:
        t_start = time.perf_counter()
        if progress:
            progress("valve identification on the twin")
        setup = make_setup(settings.seed)
        rt = measure_realtime(setup, settings, progress)
        sp, scipy_res, ref = measure_scipy(setup, settings, progress)
        if progress:
            progress("controller step")
        ctrl = measure_controller(setup, settings, scipy_res.sensors, ref)
        start = measure_start(settings, progress)
        info = machine_info()
        bench_wall = time.perf_counter() - t_start
    finally:
        restore_affinity(previous)
    report: dict[str, Any] = {
        "realtime_factor": rt["realtime_factor"],
        "scipy_speedup": sp["scipy_speedup"],
        "controller_step_us": ctrl["controller_step_us"],
        "cold_start_s": start["cold_start_s"],
        "warm_start_s": start["warm_start_s"],
        "position_difference_um": sp["position_difference_um"],
    }
    for part in (rt, sp, ctrl, start):
        for key, value in part.items():
            report.setdefault(key, value)
    report["identification_s"] = setup.identification_s
    report["trials"] = settings.trials
    report["repeats"] = settings.repeats
    report["quick"] = not settings.cold_start
    report["pinned_cpu"] = cpu
    report["targets"] = {k: f"{op} {v:g}" for k, (op, v) in TARGETS.items()}
    report["targets_met"] = {k: target_met(k, report[k]) for k in TARGETS}
    report["machine"] = info
    report["bench_wall_s"] = bench_wall
    return {k: _rounded(v) for k, v in report.items()}


def target_met(key: str, value: float | None) -> bool | None:
    """Whether ``value`` meets the target of ``key`` (None: not measured)."""
    if value is None or key not in TARGETS:
        return None
    op, target = TARGETS[key]
    return value >= target if op == ">=" else value <= target


def _rounded(value: Any) -> Any:
    if isinstance(value, float):
        return float(f"{value:.5g}") if math.isfinite(value) else value
    if isinstance(value, dict):
        return {k: _rounded(v) for k, v in value.items()}
    return value


_ROWS = (
    ("realtime_factor", "real-time factor, full run with ILC", "x"),
    ("realtime_factor_cpu", "  the same in CPU time (load-independent)", "x"),
    ("loop_realtime_factor", "  compiled loop alone (no ILC)", "x"),
    ("runner_overhead_ms_per_trial", "  runner Python work per trial", "ms"),
    ("compile_s", "  first-call overhead (compile or cache load)", "s"),
    ("scipy_speedup", "speed-up over a scipy solve_ivp loop", "x"),
    ("scipy_wall_s_per_sim_s", "  scipy loop, wall per simulated s", "s"),
    ("compiled_wall_s_per_sim_s", "  compiled loop, wall per simulated s", "s"),
    ("scipy_rhs_evaluations_per_ms", "  scipy RHS evaluations per ms (compiled: 40)", ""),
    ("position_difference_um", "position difference, window, ideal sensors", "um"),
    ("position_difference_quantised_um", "  window, shipped sensor quantisation", "um"),
    ("position_difference_horizon_um", "  whole horizon, shipped sensors", "um"),
    ("compiled_step_halving_um", "  compiled 0.1 ms vs 0.05 ms step, whole horizon", "um"),
    ("controller_step_us", "controller step, 3 axes", "us"),
    ("controller_step_cpu_us", "  the same in CPU time", "us"),
    ("controller_loop_overhead_us", "  timing-loop overhead subtracted", "us"),
    ("cold_start_s", "cold start, empty numba cache", "s"),
    ("warm_start_s", "warm start, numba cache warm", "s"),
    ("cli_import_s", "  import tumourmimic.cli", "s"),
    ("identification_s", "valve identification (in process)", "s"),
)


def format_table(report: dict[str, Any]) -> str:
    """The report as a readable table with the targets."""
    lines = [f"{'measurement':48s} {'value':>10s} {'unit':4s}  target"]
    for key, label, unit in _ROWS:
        value = report.get(key)
        text = "skipped" if value is None else f"{value:10.4g}"
        target = ""
        if key in TARGETS:
            op, goal = TARGETS[key]
            met = target_met(key, value)
            target = f"{op} {goal:g}" + ("" if met is None else ("  met" if met else "  MISSED"))
        lines.append(f"{label:48s} {text:>10s} {unit:4s}  {target}")
    m = report["machine"]
    lines.append("")
    lines.append(f"median of {report['repeats']} runs; {report['trials']} trials; scipy horizon "
                 f"{report['scipy_horizon_s']:g} s, position window the first "
                 f"{report.get('accuracy_window_s', 0.0):g} s ({report['scipy_method']}); "
                 f"start-up with --trials {report['start_trials']}")
    lines.append(f"{m['cpu']}, {m['cpu_count']} CPUs, pinned to CPU {report['pinned_cpu']}; "
                 f"python {m['python']}, numba {m['numba']}, numpy {m['numpy']}, "
                 f"scipy {m['scipy']}; load {m.get('load_average_1min', '?')}")
    return "\n".join(lines)
