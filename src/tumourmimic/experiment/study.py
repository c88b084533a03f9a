r"""Monte Carlo study over rig-parameter mismatch: how good is the tracking on *a* rig?

One run (:func:`~tumourmimic.experiment.runner.run_experiment`) tells how well the
controller does on one true rig. A phantom used for quality assurance must state its
accuracy over the rigs it may really be, so a study draws ``samples`` true rigs from the
nominal one and runs the same motion, controller and ILC on each:

.. math::

    \theta_{true}^{(k)} = \theta_{nom} (1 + s |\delta|), \quad
    |\delta| \sim U(0, r_{group}), \quad s = \pm 1,

with the ranges ``r`` of :data:`STUDY_MISMATCH` by default (masses and friction +-50 %,
valve conductances +-20 %, dead volumes +-30 %, supply pressure +-10 %, sensor noise
+-50 %: a symmetric uniform spread). Sample ``k`` is seeded by :func:`sample_seed`, a
function of the study seed and ``k`` only, so a sample is the same whatever the number of
samples, the number of workers or the executor. The result is the distribution of the
final trial's 3D RMS and maximum end-effector error (mm, from the twin's true state), the
worst samples with their parameter factors, and which factors the error follows.

Execution goes through any :class:`concurrent.futures.Executor`: a local
:class:`~concurrent.futures.ProcessPoolExecutor` by default (``spawn`` start method, so a
script calling :func:`run_study` with several workers needs the usual
``if __name__ == "__main__":`` guard), in-process with one worker, or one passed in, for
instance ``dask.distributed.Client(address).get_executor()`` (its workers need this
package installed). The function sent to a worker is top-level and its argument a
picklable frozen dataclass. A fresh worker compiles numba's kernels or loads them from
numba's cache during its first sample; :attr:`SampleResult.compile_s` measures that.

Public API
----------
- :data:`STUDY_MISMATCH`, :data:`PERCENTILES`
- :class:`StudySettings`, :func:`run_study` -> :class:`StudyResult`
  (``summary(worst=None)``, ``as_dict()``)
- :class:`SampleResult`, :func:`sample_seed`, :func:`mismatch_factors`,
  :func:`describe_percentiles`, :func:`jsonable`
- :func:`write_study_outputs` (``study.json``, ``samples.csv``, ``histogram.png``)
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import csv
import io
import json
import math
import multiprocessing
import os
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from tumourmimic import held_signals
from tumourmimic.control.parameters import ControllerParams, load_controller_params
from tumourmimic.errors import ControllerParameterError
from tumourmimic.experiment.choices import check_choices
from tumourmimic.experiment.runner import (
    RunSettings,
    check_schedule_feasible,
    run_experiment,
)
from tumourmimic.experiment.schedule import Schedule
from tumourmimic.io.atomic import atomic_directory, atomic_path, write_text_atomic
from tumourmimic.io.strict_json import jsonable
from tumourmimic.motion import Motion
from tumourmimic.rig.mismatch import ParameterMismatch
from tumourmimic.rig.params import RigParams

#: Default mismatch of a study: ranges of |delta| per group, symmetric uniform.
STUDY_MISMATCH = ParameterMismatch(
    mass=(0.0, 0.5), friction=(0.0, 0.5), conductance=(0.0, 0.2), dead_volume=(0.0, 0.3),
    supply_pressure=(0.0, 0.1), sensor_noise=(0.0, 0.5),
)
#: Percentiles of the distributions, %.
PERCENTILES = (5, 25, 50, 75, 95)
#: The two distributions a study reports (final trial, 3D, mm).
METRICS = ("final_rms_mm", "final_max_mm")

_CYLINDERS = ("1", "2", "3")
_VALVES = ("1A", "1B", "2A", "2B", "3A", "3B")


def _check_count(value: int, option: str, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ControllerParameterError(f"must be a whole number >= {minimum}, got {value!r}",
                                       source=option)


@dataclass(frozen=True)
class StudySettings:
    """What a study runs: the run settings shared by all samples, and the sampling.

    Attributes
    ----------
    controller, ilc, sensor_noise, controller_params, start_s, duration_s
        As for :class:`~tumourmimic.experiment.runner.RunSettings`, for every sample.
    samples : number of true rigs drawn
    trials : trials per sample (the final one is scored)
    seed : study seed; sample ``k`` uses :func:`sample_seed` ``(seed, k)``
    worst : number of worst samples reported
    mismatch : ranges of the parameter mismatch (:data:`STUDY_MISMATCH`)

    Raises
    ------
    ControllerParameterError
        A value out of range; ``source`` names the CLI option.
    """

    controller: str = "cascaded"
    ilc: str = "heuristic"
    samples: int = 100
    trials: int = 10
    seed: int = 0
    worst: int = 5
    mismatch: ParameterMismatch = STUDY_MISMATCH
    sensor_noise: bool = True
    controller_params: ControllerParams | None = None
    start_s: float = 0.0
    duration_s: float | None = None

    def __post_init__(self) -> None:
        check_choices(self.controller, self.ilc)
        _check_count(self.samples, "samples", 1)
        _check_count(self.trials, "trials", 1)
        _check_count(self.seed, "seed", 0)
        _check_count(self.worst, "worst", 0)

    def run_settings(self, seed: int) -> RunSettings:
        """The :class:`RunSettings` of the sample with seed ``seed`` (nothing recorded)."""
        return RunSettings(
            controller=self.controller, ilc=self.ilc, trials=self.trials, seed=seed,
            sensor_noise=self.sensor_noise, mismatch=self.mismatch,
            controller_params=self.controller_params, start_s=self.start_s,
            duration_s=self.duration_s, record=False,
        )


def sample_seed(study_seed: int, index: int) -> int:
    """The seed of sample ``index`` (0-based) of a study seeded ``study_seed``.

    Child ``index`` of ``np.random.SeedSequence(study_seed)`` (what ``spawn`` would hand
    out as its ``index``-th child), reduced to one 32-bit word: independent of how many
    samples the study has and of where the sample runs.
    """
    child = np.random.SeedSequence(int(study_seed), spawn_key=(int(index),))
    return int(child.generate_state(1, np.uint32)[0])


def mismatch_factors(nominal: RigParams, true_rig: RigParams) -> dict[str, float]:
    """The true rig's parameters as factors of the nominal ones (1.0 = as designed).

    Keys: per cylinder ``mass_i``, ``friction_force_i`` (F_C and F_S),
    ``bristle_stiffness_i`` (LuGre sigma0, sigma1), ``viscous_friction_i`` (sigma2),
    ``stribeck_velocity_i``, ``dead_volume_iA``, ``dead_volume_iB``; per valve
    ``conductance_iA``, ``conductance_iB``; ``payload_mass``, ``supply_gauge``
    (supply pressure above ambient), ``sensor_noise``.
    """

    def ratio(true_value: float, nominal_value: float) -> float:
        return float(true_value / nominal_value) if nominal_value else 1.0

    out: dict[str, float] = {}
    pairs = list(zip(_CYLINDERS, nominal.cylinders, true_rig.cylinders, strict=True))
    for name, attr in (("mass", "reduced_mass_kg"), ("friction_force", "coulomb_force_n"),
                       ("bristle_stiffness", "lugre_sigma0_n_m"),
                       ("viscous_friction", "lugre_sigma2_n_s_m"),
                       ("stribeck_velocity", "stribeck_velocity_m_s")):
        for i, nom, true in pairs:
            out[f"{name}_{i}"] = ratio(getattr(true, attr), getattr(nom, attr))
    for i, nom, true in pairs:
        out[f"dead_volume_{i}A"] = ratio(true.dead_volume_a_m3, nom.dead_volume_a_m3)
        out[f"dead_volume_{i}B"] = ratio(true.dead_volume_b_m3, nom.dead_volume_b_m3)
    for v, nom_v, true_v in zip(_VALVES, nominal.valves, true_rig.valves, strict=True):
        out[f"conductance_{v}"] = ratio(true_v.sonic_conductance_max_m3_s_pa,
                                        nom_v.sonic_conductance_max_m3_s_pa)
    out["payload_mass"] = ratio(true_rig.load.payload_mass_kg, nominal.load.payload_mass_kg)
    pn, pt = nominal.pneumatics, true_rig.pneumatics
    out["supply_gauge"] = ratio(pt.supply_pressure_pa - pt.ambient_pressure_pa,
                                pn.supply_pressure_pa - pn.ambient_pressure_pa)
    out["sensor_noise"] = ratio(true_rig.sensors.pressure_noise_pa,
                                nominal.sensors.pressure_noise_pa)
    return out


@dataclass(frozen=True)
class SampleResult:
    """One sample of a study: its true rig and how the run went.

    Attributes
    ----------
    index : 0-based sample number
    seed : its seed (mismatch, sensor noise)
    final_rms_mm, final_max_mm : 3D end-effector error of the final trial, mm
    final_rms_axis_mm : RMS error per axis (LR, AP, CC) of the final trial, mm
    trial_rms_mm : 3D RMS error of every trial, mm
    best_trial : 1-based trial with the smallest 3D RMS error
    best_rms_mm : that error, mm
    guard_actions : the ILC guard's actions (roll-backs, gain cuts), as in ``run --json``
    factors : :func:`mismatch_factors` of the sample's true rig
    wall_s : wall time of the run, s (valve identification and compile included)
    compile_s : part of ``wall_s`` numba spent compiling kernels or loading them from its
        cache: the first sample of a fresh worker process pays it (numba's event hooks are
        per process, so with a thread pool the threads' figures overlap)
    worker : ``host:pid:thread`` that ran it
    """

    index: int
    seed: int
    final_rms_mm: float
    final_max_mm: float
    final_rms_axis_mm: tuple[float, float, float]
    trial_rms_mm: tuple[float, ...]
    best_trial: int
    best_rms_mm: float
    guard_actions: tuple[dict[str, Any], ...]
    factors: dict[str, float]
    wall_s: float
    compile_s: float
    worker: str

    @property
    def finite(self) -> bool:
        """Whether both final errors are finite numbers (a diverged run is not)."""
        return math.isfinite(self.final_rms_mm) and math.isfinite(self.final_max_mm)

    def as_dict(self, *, timing: bool = True) -> dict[str, Any]:
        """Plain dict for JSON; without ``timing`` only what the seed determines."""
        d = asdict(self)
        d["guard_actions"] = list(self.guard_actions)
        d["trial_rms_mm"] = list(self.trial_rms_mm)
        d["final_rms_axis_mm"] = dict(zip(("LR", "AP", "CC"), self.final_rms_axis_mm,
                                          strict=True))
        if not timing:
            for key in ("wall_s", "compile_s", "worker"):
                del d[key]
        return d


@dataclass(frozen=True)
class _SampleTask:
    """Everything one worker needs for one sample (pickled to the worker)."""

    index: int
    seed: int
    motion: Motion
    nominal: RigParams
    settings: StudySettings


def _run_sample(task: _SampleTask) -> SampleResult:
    """Run one sample (top-level, so that any executor can pickle it)."""
    from numba.core import event

    compile_s = [0.0]

    def add(duration: float) -> None:
        compile_s[0] += duration

    t0 = time.perf_counter()
    # numba holds its compiler lock while it compiles a kernel or loads it from the cache:
    # that time is the one-off cost of a fresh worker (zero once it is warm).
    with event.install_timer("numba:compiler_lock", add):
        result = run_experiment(task.motion, task.nominal,
                                task.settings.run_settings(task.seed))
    wall = time.perf_counter() - t0
    rms = tuple(float(t.metrics.rms_mm) for t in result.trials)
    finite = [r if math.isfinite(r) else math.inf for r in rms]
    best = int(np.argmin(finite))
    final = result.trials[-1].metrics
    return SampleResult(
        index=task.index, seed=task.seed,
        final_rms_mm=float(final.rms_mm), final_max_mm=float(final.max_mm),
        final_rms_axis_mm=tuple(float(final.rms_axis_mm[a])  # type: ignore[arg-type]
                                for a in ("LR", "AP", "CC")),
        trial_rms_mm=rms, best_trial=best + 1, best_rms_mm=rms[best],
        guard_actions=tuple(result.summary()["guard_acted"]),
        factors=mismatch_factors(task.nominal, result.true_rig),
        wall_s=wall, compile_s=compile_s[0],
        worker=f"{socket.gethostname()}:{os.getpid()}:{threading.get_ident()}",
    )


def describe_percentiles(values: Sequence[float]) -> dict[str, float]:
    """``p5 ... p95`` (:data:`PERCENTILES`, linear interpolation), ``mean`` and ``max``.

    Non-finite values (diverged runs) are left out here and counted by the study; an
    empty input gives NaN everywhere.
    """
    v = np.asarray([x for x in values if math.isfinite(x)], dtype=float)
    keys = [f"p{p}" for p in PERCENTILES] + ["mean", "max"]
    if v.size == 0:
        return dict.fromkeys(keys, math.nan)
    out = {f"p{p}": float(q) for p, q in zip(PERCENTILES, np.percentile(v, PERCENTILES),
                                             strict=True)}
    out["mean"] = float(v.mean())
    out["max"] = float(v.max())
    return out


def _sensitivity(samples: Sequence[SampleResult]) -> list[dict[str, float | str]]:
    """Spearman rank correlation of each factor with the final RMS error, strongest first."""
    from scipy.stats import spearmanr

    good = [s for s in samples if s.finite]
    if len(good) < 5:
        return []
    rms = np.array([s.final_rms_mm for s in good])
    out: list[dict[str, float | str]] = []
    for name in good[0].factors:
        f = np.array([s.factors[name] for s in good])
        if np.ptp(f) == 0 or np.ptp(rms) == 0:
            continue
        rho = float(spearmanr(f, rms).statistic)
        out.append({"factor": name, "spearman_rho": rho})
    out.sort(key=lambda d: (-abs(float(d["spearman_rho"])), str(d["factor"])))
    return out


def _worst_key(s: SampleResult) -> tuple[float, int]:
    # Diverged runs first, then by final RMS error, ties by sample number.
    return (-(s.final_rms_mm if math.isfinite(s.final_rms_mm) else math.inf), s.index)


@dataclass
class StudyResult:
    """What a study produced; :meth:`summary` is ``tumourmimic study --json``.

    Attributes
    ----------
    settings : StudySettings
    motion : description of the motion
    rig : name of the nominal rig
    samples : every sample, in sample order
    wall_s : wall time of the whole study, s (pool start-up included)
    executor : what ran the samples
    local_workers : number of local worker processes (None for a passed-in executor)
    """

    settings: StudySettings
    motion: str
    rig: str
    samples: list[SampleResult]
    wall_s: float
    executor: str
    local_workers: int | None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def samples_per_s(self) -> float:
        """Throughput, samples per wall-clock second."""
        return len(self.samples) / self.wall_s if self.wall_s > 0 else math.inf

    def percentiles(self) -> dict[str, dict[str, float]]:
        """:func:`describe_percentiles` of the final RMS and maximum 3D error, mm."""
        return {m: describe_percentiles([getattr(s, m) for s in self.samples])
                for m in METRICS}

    def worst(self, n: int | None = None) -> list[SampleResult]:
        """The ``n`` samples with the largest final RMS error (diverged ones first)."""
        n = self.settings.worst if n is None else n
        return sorted(self.samples, key=_worst_key)[:n]

    def workers(self) -> list[dict[str, Any]]:
        """Per worker: samples run, their wall time and the compile part of it, s."""
        seen: dict[str, dict[str, Any]] = {}
        for x in self.samples:
            w = seen.setdefault(x.worker, {"worker": x.worker, "samples": 0, "busy_s": 0.0,
                                           "compile_s": 0.0})
            w["samples"] += 1
            w["busy_s"] += x.wall_s
            w["compile_s"] += x.compile_s
        return [{**w, "busy_s": round(w["busy_s"], 3), "compile_s": round(w["compile_s"], 3)}
                for w in seen.values()]

    def summary(self) -> dict[str, Any]:
        """Percentiles, worst cases, sensitivity and timing: one JSON-ready dict."""
        s = self.settings
        non_finite = [x.index for x in self.samples if not x.finite]
        return {
            "controller": s.controller,
            "ilc": s.ilc,
            "motion": self.motion,
            "rig": self.rig,
            "samples": len(self.samples),
            "trials": s.trials,
            "seed": s.seed,
            "sensor_noise": s.sensor_noise,
            "parameter_mismatch": {name: list(getattr(s.mismatch, name)) for name in (
                "mass", "friction", "conductance", "dead_volume", "supply_pressure",
                "sensor_noise")},
            "error_basis": "end-effector |r_true - r_ref| of the final trial, 3D, from "
                           "the twin's true state",
            "percentiles": self.percentiles(),
            "non_finite_samples": non_finite,
            "worst": [w.as_dict(timing=False) for w in self.worst()],
            "sensitivity": _sensitivity(self.samples)[:8],
            "guard_acted_samples": sum(1 for x in self.samples if x.guard_actions),
            "wall_s": round(self.wall_s, 3),
            "samples_per_s": round(self.samples_per_s, 4),
            "executor": self.executor,
            "local_workers": self.local_workers,
            "worker_load": self.workers(),
            **self.extra,
        }

    def as_dict(self) -> dict[str, Any]:
        """The summary with every sample (what ``study.json`` holds)."""
        return {**self.summary(), "sample_results": [x.as_dict() for x in self.samples]}


def _pool(workers: int) -> cf.Executor:
    # spawn, not fork: a fork of a process with threads (a notebook, a dask client, BLAS)
    # can deadlock, and spawn behaves the same on every platform. Its cost, one import and
    # one numba cache load per worker, is small next to a sample (see SampleResult.compile_s).
    # No warm-up run in an initializer: it would cost a simulation per worker to move the
    # same compile time out of the first sample, not to save it.
    return cf.ProcessPoolExecutor(max_workers=workers,
                                  mp_context=multiprocessing.get_context("spawn"))


@contextlib.contextmanager
def _workers_block_sigint(own: bool) -> Iterator[None]:
    """Start the pool's worker processes (and its threads) with SIGINT blocked.

    A Ctrl-C at a terminal goes to every process of the foreground group: without this,
    each worker would print its own KeyboardInterrupt traceback (even while it is still
    importing, before any initializer could run). A spawned child inherits the signal
    mask of the thread that started it, so SIGINT never reaches a worker; the pool's
    threads inherit it too, so the signal is always handled by this main thread. One
    arriving meanwhile stays pending and is handled when the block ends: none is lost.
    The parent stops the workers itself (:func:`_terminate_workers`).
    """
    if not own or threading.current_thread() is not threading.main_thread():
        yield
        return
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def _worker_processes(pool: cf.Executor) -> list[Any]:
    # ProcessPoolExecutor keeps its processes in ``_processes`` (dropped by shutdown())
    return list((getattr(pool, "_processes", None) or {}).values())


def _terminate_workers(processes: list[Any]) -> None:
    """Stop worker processes now (SIGTERM), not after the sample they are running."""
    for process in processes:
        with contextlib.suppress(Exception):
            process.terminate()
    for process in processes:
        with contextlib.suppress(Exception):
            process.join(timeout=5.0)


def run_study(motion: Motion, nominal: RigParams, settings: StudySettings, *,
              workers: int = 1, executor: cf.Executor | None = None,
              progress: Callable[[SampleResult, int, int], None] | None = None) -> StudyResult:
    """Run ``settings.samples`` closed-loop runs, each on its own true rig.

    Parameters
    ----------
    motion : Motion
        End-effector motion, mm (the same for every sample).
    nominal : RigParams
        The rig as the controller knows it; each sample's twin is a mismatched copy.
    settings : StudySettings
    workers : int
        Local worker processes when no ``executor`` is given; 1 runs the samples in this
        process, one after another.
    executor : concurrent.futures.Executor, optional
        Runs the samples instead (``submit`` returning :class:`concurrent.futures.Future`
        objects), e.g. a ``ThreadPoolExecutor`` or ``dask.distributed.Client.get_executor()``.
        It is left running; the caller owns it.
    progress : callable, optional
        ``progress(sample, done, total)`` in this thread as each sample completes.

    Returns
    -------
    StudyResult
        Identical numbers (timing aside) for the same seed, whatever runs the samples.

    Raises
    ------
    TumourMimicError
        From the first sample that fails with one (an infeasible motion, for instance);
        the samples not yet started are cancelled. Other exceptions propagate likewise.
    """
    _check_count(workers, "workers", 1)
    # Read the controller settings once here: every sample then runs with the same ones.
    if settings.controller_params is None:
        settings = replace(settings, controller_params=load_controller_params())
    assert settings.controller_params is not None
    # Refuse an infeasible motion here, once, rather than in every worker.
    rate = settings.controller_params.rates.control_rate_hz
    check_schedule_feasible(Schedule(motion, rate, settings.trials, start_s=settings.start_s,
                                     duration_s=settings.duration_s), nominal)
    tasks = [_SampleTask(k, sample_seed(settings.seed, k), motion, nominal, settings)
             for k in range(settings.samples)]
    total = len(tasks)
    wall0 = time.perf_counter()
    results: list[SampleResult] = []
    if executor is None and workers == 1:
        for task in tasks:
            results.append(_run_sample(task))
            if progress:
                progress(results[-1], len(results), total)
        name = "in-process"
    else:
        own = executor is None
        pool = _pool(min(workers, total)) if own else executor
        assert pool is not None
        name = (f"local process pool ({min(workers, total)} workers)" if own
                else f"{type(pool).__module__}.{type(pool).__qualname__}")
        futures: list[cf.Future[SampleResult]] = []
        try:
            # Held: a worker is started, then sent its start-up data; a signal between
            # the two would leave it to die with a traceback (see held_signals).
            with held_signals.held(), _workers_block_sigint(own):
                futures = [pool.submit(_run_sample, task) for task in tasks]
            pending = set(futures)
            while pending:
                # Wake now and then: a signal swallowed by a finaliser is raised here
                # (held_signals.checkpoint), so a stop never waits for the whole study.
                done, pending = cf.wait(pending, timeout=0.25,
                                        return_when=cf.FIRST_COMPLETED)
                held_signals.checkpoint()
                for future in sorted(done, key=futures.index):
                    results.append(future.result())
                    if progress:
                        progress(results[-1], len(results), total)
        except BaseException:
            for future in futures:
                future.cancel()
            if own:
                processes = _worker_processes(pool)
                pool.shutdown(wait=False, cancel_futures=True)
                _terminate_workers(processes)
            raise
        if own:
            pool.shutdown(wait=True)
    results.sort(key=lambda r: r.index)
    return StudyResult(
        settings=settings, motion=motion.description, rig=nominal.name, samples=results,
        wall_s=time.perf_counter() - wall0, executor=name,
        local_workers=(min(workers, total) if executor is None else None),
    )


# ---------------------------------------------------------------------------------------
# Output files


def _csv_text(result: StudyResult) -> str:
    buf = io.StringIO()
    factor_names = list(result.samples[0].factors) if result.samples else []
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["sample", "seed", "final_rms_mm", "final_max_mm", "final_rms_LR_mm",
                     "final_rms_AP_mm", "final_rms_CC_mm", "best_trial", "best_rms_mm",
                     "guard_actions", "wall_s", *factor_names])
    for s in result.samples:
        writer.writerow([s.index, s.seed, f"{s.final_rms_mm:.6g}", f"{s.final_max_mm:.6g}",
                         *(f"{v:.6g}" for v in s.final_rms_axis_mm), s.best_trial,
                         f"{s.best_rms_mm:.6g}", len(s.guard_actions), f"{s.wall_s:.3f}",
                         *(f"{s.factors[n]:.6f}" for n in factor_names)])
    return buf.getvalue()


def plot_histogram(result: StudyResult, path: str | Path) -> None:
    """Histograms of the final 3D RMS and maximum error with the percentiles marked (PNG).

    Drawn on a bare :class:`matplotlib.figure.Figure`: no pyplot, so the caller's
    matplotlib backend (a notebook's, say) is left alone.
    """
    from matplotlib.figure import Figure

    pct = result.percentiles()
    fig = Figure(figsize=(11, 4.2), layout="tight")
    axs = fig.subplots(1, 2)
    styles = {"p5": ":", "p25": "--", "p50": "-", "p75": "--", "p95": ":"}
    for ax, metric, label in zip(axs, METRICS, ("final-trial 3D RMS error, mm",
                                                "final-trial 3D maximum error, mm"),
                                 strict=True):
        values = np.array([getattr(s, metric) for s in result.samples])
        values = values[np.isfinite(values)]
        ax.hist(values, bins=max(5, min(30, values.size // 3)), color="tab:blue",
                alpha=0.6, edgecolor="white", label=f"{values.size} samples")
        marks = [(key, "tab:red", style) for key, style in styles.items()]
        for key, color, style in [*marks, ("mean", "black", "-.")]:
            if math.isfinite(pct[metric][key]):
                ax.axvline(pct[metric][key], color=color, ls=style, lw=1.2,
                           label=f"{key} = {pct[metric][key]:.4g} mm")
        ax.set_xlabel(label)
        ax.set_ylabel("samples")
        ax.legend(fontsize=7)
    s = result.settings
    fig.suptitle(f"{s.controller} + ILC {s.ilc}, {len(result.samples)} mismatched rigs, "
                 f"{s.trials} trials each (seed {s.seed})", fontsize=10)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")


def write_study_outputs(result: StudyResult, out_dir: str | Path, *,
                        force: bool = False) -> list[Path]:
    """Write ``study.json``, ``samples.csv`` and ``histogram.png`` as the folder ``out_dir``.

    The folder appears complete or not at all (:func:`~tumourmimic.io.atomic.atomic_directory`);
    an existing ``out_dir`` is refused unless ``force``, which replaces it as a whole.

    Returns
    -------
    list of Path
        The files written (their final names).
    """
    names = ("study.json", "samples.csv", "histogram.png")
    final = Path(out_dir)
    with atomic_directory(final, force=force) as out:
        text = json.dumps(jsonable(result.as_dict()), indent=1, allow_nan=False)
        write_text_atomic(out / names[0], text + "\n")
        write_text_atomic(out / names[1], _csv_text(result))
        plot_histogram(result, out / names[2])
    return [final / name for name in names]
