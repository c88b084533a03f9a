"""The QA record of a run: identification, error statistics, gamma pass rate, verdict.

``tumourmimic report RESULTS_DIR`` reads what ``tumourmimic run --out RESULTS_DIR`` wrote
(``results.h5`` and ``summary.json``) and computes, from the recorded time series alone:

- per axis (LR, AP, CC) and for the 3D norm: mean, SD, RMS, maximum of ``|e|`` and the 1st
  and 99th percentiles of the error ``e = r_true - r_ref`` (mm), over the scored samples of
  the completed trials (the ramps and an interrupted trial are not scored);
- per trial: RMS and maximum 3D error and the gamma pass rate;
- the gamma-style pass rate (:mod:`tumourmimic.report.gamma`) with the distance and time
  tolerances, in 3D (the verdict) and per axis (for information);
- the verdict: **PASS** when the run completed every requested trial (no detected fault,
  no stop or e-stop) and the 3D gamma pass rate is at least the required rate; else FAIL,
  with the reasons.

Accuracy is judged on the twin's TRUE end-effector state (``r_true``), as the run was; the
report says so. The settings are identified by a SHA-256 hash of their canonical JSON
(:func:`settings_record`), so two records of the same settings show the same hash.

Both outputs are one self-contained file, written atomically: ``.pdf`` through
matplotlib's ``PdfPages`` (the plotting library the project already uses: vector figures
and text, no further dependency) and ``.html`` with the figures embedded as PNG.
"""

from __future__ import annotations

import base64
import datetime as _dt
import hashlib
import html
import io
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.backends.backend_pdf import PdfPages
from matplotlib.figure import Figure

from tumourmimic import __version__
from tumourmimic.errors import ResultsFileError
from tumourmimic.io.atomic import atomic_path, write_text_atomic
from tumourmimic.io.digest import file_sha256
from tumourmimic.report.gamma import gamma_passes
from tumourmimic.report.qa_tolerances import (
    DEFAULT_MIN_PASS_RATE,
    DEFAULT_TOLERANCE_MM,
    DEFAULT_TOLERANCE_MS,
)

AXES = ("LR", "AP", "CC")
#: The settings that identify a run (keys of ``summary.json`` / the HDF5 attributes).
SETTINGS_KEYS = ("controller", "ilc", "trials_requested", "motion", "rig", "true_rig", "seed",
                 "sensor_noise", "parameter_mismatch", "rate_hz", "settle_time_s", "scoring",
                 "faults_injected")


@dataclass
class Piece:
    """One recorded piece of a run (lead-in, trial, lead-out or an interrupted piece)."""

    name: str
    kind: str           # "trial", "lead_in", "lead_out" or "interrupted"
    trial: int          # 1-based for trials (and an interrupted trial), else 0
    complete: bool
    t: np.ndarray       # (N,) s
    r_ref_mm: np.ndarray
    r_true_mm: np.ndarray
    scored: np.ndarray  # (N,) bool


@dataclass
class RunRecord:
    """What a results folder holds about a run."""

    directory: Path
    attrs: dict[str, Any]
    summary: dict[str, Any]
    pieces: list[Piece]
    h5_sha256: str
    figures: list[Path] = field(default_factory=list)

    @property
    def trials(self) -> list[Piece]:
        """The completed trials, in order."""
        return [p for p in self.pieces if p.kind == "trial" and p.complete]


def _attr(v: Any) -> Any:
    if isinstance(v, bytes):
        v = v.decode()
    if isinstance(v, np.generic):
        return v.item()
    return v


def load_run(results_dir: str | Path) -> RunRecord:
    """Read ``results.h5`` and ``summary.json`` of a results folder.

    Raises
    ------
    ResultsFileError
        The folder, a file or a dataset is missing or unreadable.
    """
    d = Path(results_dir)
    if not d.is_dir():
        raise ResultsFileError("not a results folder (no such directory)", source=str(d))
    h5 = d / "results.h5"
    if not h5.is_file():
        raise ResultsFileError("no results.h5 here: write one with `tumourmimic run --out "
                               "DIR`", source=str(d))
    try:
        with h5py.File(h5, "r") as f:
            attrs = {k: _attr(v) for k, v in f.attrs.items()}
            pieces = []
            for name in f:
                g = f[name]
                if not isinstance(g, h5py.Group) or "t" not in g:
                    continue
                ga = {k: _attr(v) for k, v in g.attrs.items()}
                kind = str(ga.get("piece", "trial"))
                complete = bool(ga.get("complete", True))
                trial = 0  # numbered below, in time order
                if not complete:
                    trial = int(ga.get("trial", 0))
                    kind = "interrupted"
                pieces.append(Piece(name, kind, trial, complete, g["t"][()],
                                    g["r_ref"][()] * 1e3, g["r_true"][()] * 1e3,
                                    g["scored"][()].astype(bool)))
    except (OSError, KeyError) as err:
        raise ResultsFileError(f"cannot read: {err}", source=str(h5)) from None
    pieces.sort(key=lambda p: float(p.t[0]) if p.t.size else 0.0)
    j = 0
    for p in pieces:
        if p.kind == "trial":
            j += 1
            p.trial = j
    summary_path = d / "summary.json"
    if summary_path.is_file():
        try:
            summary = json.loads(summary_path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as err:
            raise ResultsFileError(f"cannot read: {err}", source=str(summary_path)) from None
    else:
        summary = json.loads(str(attrs.get("summary_json", "{}")))
    figures = [d / n for n in ("tracking.png", "error.png", "pneumatics.png",
                               "convergence.png") if (d / n).is_file()]
    return RunRecord(d, attrs, summary, pieces, file_sha256(h5), figures)


def settings_record(run: RunRecord) -> dict[str, Any]:
    """The settings that identify the run (see :data:`SETTINGS_KEYS`), from its files."""
    s, a = run.summary, run.attrs
    fault = s.get("fault") or {}
    stopped = s.get("stopped") or {}
    requested = stopped.get("trials_requested")
    if requested is None:
        requested = len([p for p in run.pieces if p.kind in ("trial", "interrupted")
                         and (p.kind == "trial" or p.trial)])
    values = {
        "controller": s.get("controller", a.get("controller")),
        "ilc": s.get("ilc", a.get("ilc")),
        "trials_requested": requested,
        "motion": s.get("motion", a.get("motion")),
        "rig": s.get("rig", a.get("rig")),
        "true_rig": a.get("true_rig"),
        "seed": s.get("seed", a.get("seed")),
        "sensor_noise": s.get("sensor_noise"),
        "parameter_mismatch": s.get("parameter_mismatch"),
        "rate_hz": a.get("rate_hz"),
        "settle_time_s": s.get("settle_time_s", a.get("settle_time_s")),
        "scoring": s.get("scoring", a.get("scoring")),
        "faults_injected": fault.get("injected", []),
    }
    return {k: values[k] for k in SETTINGS_KEYS}


def settings_hash(settings: dict[str, Any]) -> str:
    """SHA-256 of the canonical JSON (sorted keys, no spaces) of ``settings``."""
    text = json.dumps(settings, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def error_statistics(err_mm: np.ndarray) -> dict[str, float]:
    """Mean, SD (population), RMS, max |e|, 1st and 99th percentile of one error series."""
    e = np.asarray(err_mm, dtype=float)
    return {"mean_mm": float(np.mean(e)), "sd_mm": float(np.std(e)),
            "rms_mm": float(np.sqrt(np.mean(e * e))), "max_abs_mm": float(np.max(np.abs(e))),
            "p01_mm": float(np.percentile(e, 1)), "p99_mm": float(np.percentile(e, 99))}


@dataclass
class QAResult:
    """Everything the QA record states (plain data; :meth:`as_dict` for JSON)."""

    identification: dict[str, Any]
    settings: dict[str, Any]
    settings_sha256: str
    tolerance_mm: float
    tolerance_ms: float
    min_pass_rate_percent: float
    scored_samples: int
    axis_stats: dict[str, dict[str, float]]
    norm_stats: dict[str, float]
    pass_rate_percent: float | None
    pass_rate_axis_percent: dict[str, float]
    trials: list[dict[str, Any]]
    verdict: str
    reasons: list[str]
    basis: str
    # for the figures, not the JSON
    timeline: dict[str, np.ndarray] = field(repr=False, default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict (no arrays)."""
        out = {k: v for k, v in self.__dict__.items() if k != "timeline"}
        return json.loads(json.dumps(out, default=float))


def compute_qa(run: RunRecord, *, tolerance_mm: float = DEFAULT_TOLERANCE_MM,
               tolerance_ms: float = DEFAULT_TOLERANCE_MS,
               min_pass_rate: float = DEFAULT_MIN_PASS_RATE) -> QAResult:
    """The QA numbers of a run from its recorded series (see the module docstring)."""
    if not tolerance_mm > 0 or not tolerance_ms >= 0 or not 0 <= min_pass_rate <= 100:
        raise ValueError("need tolerance_mm > 0, tolerance_ms >= 0, 0 <= min_pass_rate <= 100")
    pieces = run.pieces
    if not pieces:
        raise ResultsFileError("results.h5 holds no recorded time series",
                               source=str(run.directory / "results.h5"))
    # The whole run as one timeline: a window of the gamma test may reach across a
    # trial boundary (the rig never stops between periods).
    t = np.concatenate([p.t for p in pieces])
    r_ref = np.concatenate([p.r_ref_mm for p in pieces])
    r_true = np.concatenate([p.r_true_mm for p in pieces])
    counted = np.concatenate([p.scored & (p.kind == "trial" and p.complete) for p in pieces])
    trial_of = np.concatenate([np.full(p.t.size, p.trial if p.kind == "trial" else 0)
                               for p in pieces])
    err = r_true - r_ref
    tol_s = tolerance_ms * 1e-3
    n_scored = int(counted.sum())
    reasons: list[str] = []
    axis_stats: dict[str, dict[str, float]] = {}
    norm_stats: dict[str, float] = {}
    rate: float | None = None
    rate_axis: dict[str, float] = {}
    trial_rows: list[dict[str, Any]] = []
    passes_all = np.zeros(t.size, dtype=bool)
    if n_scored:
        e = err[counted]
        for i, a in enumerate(AXES):
            axis_stats[a] = error_statistics(e[:, i])
        norm = np.linalg.norm(e, axis=1)
        norm_stats = {"mean_mm": float(np.mean(norm)), "sd_mm": float(np.std(norm)),
                      "rms_mm": float(np.sqrt(np.mean(norm**2))),
                      "max_mm": float(np.max(norm)), "p99_mm": float(np.percentile(norm, 99))}
        passes = gamma_passes(t, r_ref, r_true, distance_tol=tolerance_mm,
                              time_tol_s=tol_s, evaluate=counted)
        passes_all[counted] = passes
        rate = 100.0 * float(np.mean(passes))
        for i, a in enumerate(AXES):
            rate_axis[a] = 100.0 * float(np.mean(gamma_passes(
                t, r_ref[:, i], r_true[:, i], distance_tol=tolerance_mm, time_tol_s=tol_s,
                evaluate=counted)))
        for p in run.trials:
            m = counted & (trial_of == p.trial)
            en = np.linalg.norm(err[m], axis=1)
            trial_rows.append({"trial": p.trial, "samples": int(m.sum()),
                               "rms_mm": float(np.sqrt(np.mean(en**2))),
                               "max_mm": float(np.max(en)),
                               "pass_rate_percent": 100.0 * float(np.mean(passes_all[m]))})
        if rate < min_pass_rate:
            reasons.append(f"gamma pass rate {rate:.2f} % is below {min_pass_rate:g} % "
                           f"({tolerance_mm:g} mm, {tolerance_ms:g} ms)")
    else:
        reasons.append("no completed trial: nothing was scored")
    s = run.summary
    fault = s.get("fault") or {}
    if fault.get("detected"):
        det = fault["detected"]
        reasons.append(f"ended by a detected fault: {det.get('name')} ({det.get('channel')}) "
                       f"at t = {float(det.get('t_s', float('nan'))):.3f} s")
    stopped = s.get("stopped")
    if stopped:
        # trials_done counts the trials finished when the stop was asked for; a stop lets
        # the trial under way finish, so the record counts the completed trials themselves
        where = (f"trial {stopped['trial']}" if stopped.get("trial") else
                 str(stopped.get("piece", "?")))
        reasons.append(f"ended by the operator: {stopped.get('action')} at t = "
                       f"{float(stopped.get('t_s', float('nan'))):.3f} s in {where}; "
                       f"{len(run.trials)} of {stopped.get('trials_requested')} trials "
                       "completed")
    if any(p.kind == "interrupted" for p in pieces) and not (fault.get("detected") or stopped):
        reasons.append("a piece of the run is incomplete")
    settings = settings_record(run)
    if not reasons and settings["trials_requested"] != len(run.trials):
        reasons.append(f"{len(run.trials)} of {settings['trials_requested']} trials completed")
    ident = {
        "results_folder": str(run.directory.resolve()),
        "results_h5_sha256": run.h5_sha256,
        "run_created_utc": run.attrs.get("created_utc"),
        "run_software": f"tumourmimic {run.attrs.get('tumourmimic_version', '?')}",
        "report_software": f"tumourmimic {__version__}",
        "report_created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "motion": settings["motion"],
        "rig": settings["rig"],
        "plant": _plant(s, settings),
    }
    return QAResult(
        identification=ident, settings=settings, settings_sha256=settings_hash(settings),
        tolerance_mm=tolerance_mm, tolerance_ms=tolerance_ms,
        min_pass_rate_percent=min_pass_rate, scored_samples=n_scored,
        axis_stats=axis_stats, norm_stats=norm_stats, pass_rate_percent=rate,
        pass_rate_axis_percent=rate_axis, trials=trial_rows,
        verdict="FAIL" if reasons else "PASS", reasons=reasons,
        basis=str(s.get("error_basis", "end-effector r_true - r_ref from the twin's true "
                                        "state")),
        timeline={"t": t, "r_ref": r_ref, "r_true": r_true, "counted": counted,
                  "passes": passes_all},
    )


def _plant(summary: dict[str, Any], settings: dict[str, Any]) -> str:
    """What the run drove: the twin's true rig, or the I/O box (``run/console --io``)."""
    rt = summary.get("realtime")
    if rt:
        # the runner's twin settings (mismatch, noise) did not act on a remote plant
        return (f"I/O box {rt.get('io')} ({rt.get('mode')}; the box says: "
                f"{rt.get('box_rig')})")
    return str(settings["true_rig"] or "?")


# ----------------------------------------------------------------------------- figures

_COLORS = ("tab:blue", "tab:orange", "tab:green")


def _figure_error(qa: QAResult) -> Figure:
    tl = qa.timeline
    t, err, counted, ok = tl["t"], tl["r_true"] - tl["r_ref"], tl["counted"], tl["passes"]
    fig = Figure(figsize=(8.27, 5.8))
    axs = fig.subplots(4, 1, sharex=True)
    for i, ax in enumerate(axs[:3]):
        ax.plot(t, err[:, i], color=_COLORS[i], lw=0.8)
        ax.axhspan(-qa.tolerance_mm, qa.tolerance_mm, color="tab:green", alpha=0.08,
                   zorder=0)
        ax.set_ylabel(f"{AXES[i]} [mm]")
    norm = np.linalg.norm(err, axis=1)
    axs[3].plot(t, norm, color="k", lw=0.8, label="|e| 3D")
    axs[3].axhline(qa.tolerance_mm, color="tab:red", lw=0.8, ls="--", label="tolerance")
    bad = counted & ~ok
    if bad.any():
        axs[3].plot(t[bad], norm[bad], "x", color="tab:red", ms=3, label="gamma fail")
    axs[3].set_ylabel("3D [mm]")
    axs[3].set_xlabel("time from the start of the run [s]")
    axs[3].legend(loc="upper right", fontsize=7)
    for ax in axs:
        _shade_unscored(ax, t, counted)
        ax.grid(alpha=0.3)
    fig.suptitle(f"error r_true - r_ref (green band: +-{qa.tolerance_mm:g} mm; grey: not "
                 f"scored)", fontsize=9)
    fig.tight_layout()
    return fig


def _shade_unscored(ax: Any, t: np.ndarray, counted: np.ndarray) -> None:
    edges = np.flatnonzero(np.diff(np.concatenate(([1], counted.astype(int), [1]))))
    for a, b in zip(edges[::2], edges[1::2], strict=False):
        if b > a:
            ax.axvspan(t[a], t[min(b, t.size - 1)], color="0.5", alpha=0.15, lw=0)


def _figure_tracking(qa: QAResult) -> Figure:
    tl = qa.timeline
    fig = Figure(figsize=(8.27, 5.0))
    axs = fig.subplots(3, 1, sharex=True)
    for i, ax in enumerate(axs):
        ax.plot(tl["t"], tl["r_ref"][:, i], "--", color="0.3", lw=1.0, label="reference")
        ax.plot(tl["t"], tl["r_true"][:, i], color=_COLORS[i], lw=0.8, label="true")
        ax.set_ylabel(f"{AXES[i]} [mm]")
        ax.grid(alpha=0.3)
    axs[0].legend(loc="upper right", fontsize=7)
    axs[-1].set_xlabel("time from the start of the run [s]")
    fig.suptitle("reference and true end-effector position", fontsize=9)
    fig.tight_layout()
    return fig


def _figure_histograms(qa: QAResult) -> Figure:
    tl = qa.timeline
    err = (tl["r_true"] - tl["r_ref"])[tl["counted"]]
    fig = Figure(figsize=(8.27, 2.8))
    axs = fig.subplots(1, 3, sharey=True)
    for i, ax in enumerate(axs):
        if err.size:
            ax.hist(err[:, i], bins=60, color=_COLORS[i])
            st = qa.axis_stats[AXES[i]]
            for q in ("p01_mm", "p99_mm"):
                ax.axvline(st[q], color="k", lw=0.8, ls=":")
        ax.set_xlabel(f"{AXES[i]} error [mm]")
        ax.grid(alpha=0.3)
    axs[0].set_ylabel("samples")
    fig.suptitle("error distribution of the scored samples (dotted: 1st, 99th percentile)",
                 fontsize=9)
    fig.tight_layout()
    return fig


def _figure_trials(qa: QAResult) -> Figure | None:
    if len(qa.trials) < 2:
        return None
    fig = Figure(figsize=(8.27, 2.8))
    ax1, ax2 = fig.subplots(1, 2)
    k = [r["trial"] for r in qa.trials]
    ax1.semilogy(k, [r["rms_mm"] for r in qa.trials], "o-", label="RMS 3D")
    ax1.semilogy(k, [r["max_mm"] for r in qa.trials], "s-", label="max 3D")
    ax1.set_xlabel("trial")
    ax1.set_ylabel("error [mm]")
    ax1.legend(fontsize=7)
    ax2.plot(k, [r["pass_rate_percent"] for r in qa.trials], "o-", color="tab:purple")
    ax2.axhline(qa.min_pass_rate_percent, color="tab:red", ls="--", lw=0.8)
    ax2.set_xlabel("trial")
    ax2.set_ylabel("gamma pass rate [%]")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    fig.suptitle("per trial", fontsize=9)
    fig.tight_layout()
    return fig


def figures(qa: QAResult) -> list[Figure]:
    """The report's figures (matplotlib ``Figure`` objects, no pyplot: thread-safe)."""
    figs = [_figure_error(qa), _figure_tracking(qa)]
    if qa.scored_samples:
        figs.append(_figure_histograms(qa))
    trials = _figure_trials(qa)
    if trials is not None:
        figs.append(trials)
    return figs


# ----------------------------------------------------------------------------- text

def _fmt(v: Any, digits: int = 4) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def _tables(qa: QAResult) -> list[tuple[str, list[str], list[list[str]]]]:
    """(title, header, rows) of every table of the record, for both formats."""
    ident = [[k.replace("_", " "), str(v)] for k, v in qa.identification.items()]
    sett = [[k.replace("_", " "), json.dumps(v) if isinstance(v, dict | list) else str(v)]
            for k, v in qa.settings.items()]
    sett.append(["settings SHA-256", qa.settings_sha256])
    stats_hdr = ["axis", "mean", "SD", "RMS", "max |e|", "1st pct", "99th pct", "gamma %"]
    stats = []
    for a in AXES:
        st = qa.axis_stats.get(a)
        if st is None:
            continue
        stats.append([a, *(_fmt(st[k]) for k in ("mean_mm", "sd_mm", "rms_mm", "max_abs_mm",
                                                 "p01_mm", "p99_mm")),
                      _fmt(qa.pass_rate_axis_percent.get(a), 2)])
    if qa.norm_stats:
        n = qa.norm_stats
        stats.append(["3D |e|", _fmt(n["mean_mm"]), _fmt(n["sd_mm"]), _fmt(n["rms_mm"]),
                      _fmt(n["max_mm"]), "-", _fmt(n["p99_mm"]), _fmt(qa.pass_rate_percent, 2)])
    trials = [[str(r["trial"]), str(r["samples"]), _fmt(r["rms_mm"]), _fmt(r["max_mm"]),
               _fmt(r["pass_rate_percent"], 2)] for r in qa.trials]
    return [
        ("Identification", ["item", "value"], ident),
        ("Settings", ["setting", "value"], sett),
        ("Error statistics, mm (scored samples of the completed trials)", stats_hdr, stats),
        ("Per trial", ["trial", "samples", "RMS 3D mm", "max 3D mm", "gamma %"], trials),
    ]


def _verdict_lines(qa: QAResult) -> list[str]:
    rate = "-" if qa.pass_rate_percent is None else f"{qa.pass_rate_percent:.2f} %"
    lines = [f"Verdict: {qa.verdict}",
             f"gamma-style pass rate (3D): {rate}; tolerances {qa.tolerance_mm:g} mm, "
             f"{qa.tolerance_ms:g} ms; required >= {qa.min_pass_rate_percent:g} %",
             f"error basis: {qa.basis}; {qa.scored_samples} scored samples"]
    lines += [f"reason: {r}" for r in qa.reasons]
    return lines


_GAMMA_TEXT = ("A reference sample passes when the true path comes within {d:g} mm of it "
               "within +-{tau:g} ms (distance to agreement in time, rectangular acceptance "
               "region). PASS requires every requested trial completed (no fault, no stop) "
               "and a 3D pass rate of at least {rate:g} %.")


# ----------------------------------------------------------------------------- writers

def write_pdf(qa: QAResult, path: str | Path) -> None:
    """The record as a PDF (A4 pages: text and tables, then the figures), atomically."""
    with atomic_path(path) as tmp, PdfPages(tmp, metadata={
            "Title": "tumourmimic QA record", "Creator": f"tumourmimic {__version__}"}) as pdf:
        _pdf_text_pages(qa, pdf)
        for fig in figures(qa):
            FigureCanvasAgg(fig)
            pdf.savefig(fig)


def _pdf_text_pages(qa: QAResult, pdf: PdfPages) -> None:
    # Each page is a figure with text placed line by line (monospace tables).
    lines: list[tuple[str, dict[str, Any]]] = [
        ("tumourmimic QA record", {"size": 15, "weight": "bold"}),
        ("", {})]
    color = "tab:green" if qa.verdict == "PASS" else "tab:red"
    for k, line in enumerate(_verdict_lines(qa)):
        lines.append((line, {"size": 13 if k == 0 else 8.5, "weight": "bold" if k == 0
                             else "normal", "color": color if k == 0 else "k"}))
    lines += [(w, {"size": 7.5, "style": "italic"}) for w in _wrap(_GAMMA_TEXT.format(
        d=qa.tolerance_mm, tau=qa.tolerance_ms, rate=qa.min_pass_rate_percent), 110)]
    for title, header, rows in _tables(qa):
        lines += [("", {}), (title, {"size": 10, "weight": "bold"})]
        widths = [max(len(str(r[c])) for r in [header, *rows]) for c in range(len(header))]
        if len(header) == 2:  # item/value: wrap the value
            wk = widths[0]
            for r in [header, *rows]:
                for m, chunk in enumerate(_wrap(str(r[1]), 100 - wk) or [""]):
                    lines.append(((r[0] if m == 0 else "").ljust(wk) + "  " + chunk,
                                  {"size": 7.5, "family": "monospace"}))
        else:
            for r in [header, *rows]:
                lines.append(("  ".join(str(c).rjust(w) for c, w in zip(r, widths,
                                                                        strict=True)),
                              {"size": 7.5, "family": "monospace"}))
    per_page = 62
    for start in range(0, len(lines), per_page):
        fig = Figure(figsize=(8.27, 11.69))
        FigureCanvasAgg(fig)
        y = 0.96
        for text, style in lines[start:start + per_page]:
            fig.text(0.06, y, text, va="top", **style)
            y -= 0.0148 if style.get("size", 8) < 9 else 0.022
        pdf.savefig(fig)


def _wrap(text: str, width: int) -> list[str]:
    out: list[str] = []
    line = ""
    for word in text.split(" "):
        while len(word) > width:  # a hash or a path: cut it
            if line:
                out.append(line)
                line = ""
            out.append(word[:width])
            word = word[width:]
        if len(line) + len(word) + 1 > width and line:
            out.append(line)
            line = word
        else:
            line = f"{line} {word}".strip()
    if line:
        out.append(line)
    return out


def render_html(qa: QAResult) -> str:
    """The record as one self-contained HTML page (figures embedded as PNG)."""
    esc = html.escape
    color = "#1a7f37" if qa.verdict == "PASS" else "#c62828"
    parts = ["<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
             "<title>tumourmimic QA record</title><style>",
             "body{font-family:sans-serif;max-width:60em;margin:2em auto;color:#222}",
             "table{border-collapse:collapse;margin:.5em 0 1.5em}td,th{border:1px solid #ccc;"
             "padding:.2em .6em;text-align:right;font-size:.9em}th{background:#f3f3f3}",
             "td:first-child,th:first-child{text-align:left}.verdict{font-size:1.6em;"
             f"font-weight:bold;color:{color}}}img{{max-width:100%}}",
             "</style></head><body><h1>tumourmimic QA record</h1>"]
    v = _verdict_lines(qa)
    parts.append(f"<p class='verdict' id='verdict'>{esc(v[0])}</p><ul>")
    parts += [f"<li>{esc(line)}</li>" for line in v[1:]]
    rule = _GAMMA_TEXT.format(d=qa.tolerance_mm, tau=qa.tolerance_ms,
                              rate=qa.min_pass_rate_percent)
    parts.append(f"</ul><p><em>{esc(rule)}</em></p>")
    for title, header, rows in _tables(qa):
        parts.append(f"<h2>{esc(title)}</h2><table><tr>"
                     + "".join(f"<th>{esc(h)}</th>" for h in header) + "</tr>")
        for r in rows:
            parts.append("<tr>" + "".join(f"<td>{esc(str(c))}</td>" for c in r) + "</tr>")
        parts.append("</table>")
    parts.append("<h2>Figures</h2>")
    for fig in figures(qa):
        buf = io.BytesIO()
        FigureCanvasAgg(fig).print_png(buf)
        b64 = base64.b64encode(buf.getvalue()).decode("ascii")
        parts.append(f"<p><img alt='figure' src='data:image/png;base64,{b64}'></p>")
    parts.append("</body></html>")
    return "\n".join(parts)


def write_report(qa: QAResult, path: str | Path) -> Path:
    """Write the record as ``.pdf`` or ``.html`` (by the suffix of ``path``), atomically."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".pdf":
        write_pdf(qa, p)
    elif suffix in (".html", ".htm"):
        write_text_atomic(p, render_html(qa))
    else:
        raise ResultsFileError("the report must end in .pdf or .html", source=str(p))
    return p


def report_run(results_dir: str | Path, out: str | Path, *,
               tolerance_mm: float = DEFAULT_TOLERANCE_MM,
               tolerance_ms: float = DEFAULT_TOLERANCE_MS,
               min_pass_rate: float = DEFAULT_MIN_PASS_RATE) -> QAResult:
    """Load a results folder, compute the record and write it to ``out``."""
    qa = compute_qa(load_run(results_dir), tolerance_mm=tolerance_mm,
                    tolerance_ms=tolerance_ms, min_pass_rate=min_pass_rate)
    write_report(qa, out)
    return qa


__all__: Sequence[str] = ("QAResult", "RunRecord", "compute_qa", "error_statistics",
                          "load_run", "render_html", "report_run", "settings_hash",
                          "settings_record", "write_pdf", "write_report")
