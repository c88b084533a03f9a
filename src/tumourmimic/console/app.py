"""``tumourmimic console``: the operator console in the browser (NiceGUI).

Three pages share one server-side state (:class:`Console`), so every tab sees the same
motion choice and the same run:

- **Motion** (``/motion``): the motion library with its parameters or an uploaded trace,
  the run's reference over lead-in, one trial and lead-out, and the feasibility check on
  the rig's limits, every violation listed and shaded on the plot.
- **Run** (``/run``): controller, ILC, trials, seed, an optional injected fault and the
  display speed; start, pause after the current trial, resume, stop, E-STOP; live plots
  (reference, true and measured position per axis, the error, chamber pressures, valve
  commands), the learning curve per trial, and a banner saying what ended a run early,
  where and when.
- **Results** (``/results``): the runs in the results folder with their metrics, figures,
  files and QA record.

The plant is the digital twin, or with ``io_url`` the I/O box at ``udp://HOST:PORT``
(:mod:`tumourmimic.console.worker` says how a run on a box differs); the header names it.

NiceGUI serves its own JavaScript (Vue, Quasar, ECharts) from the Python package: the
console needs no network beyond the browser's connection to it.
"""

from __future__ import annotations

import datetime as _dt
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tumourmimic.console.worker import LiveRun, RunRequest

MODELS = ("seppenwoolde", "sin", "cos4", "cos6", "sawtooth", "sharkfin", "hysteresis3d")
SPEEDS = {"real time (1x)": 1.0, "2x": 2.0, "5x": 5.0, "10x": 10.0, "as fast as possible": None}
AXES = ("LR", "AP", "CC")
_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c")
_RUN_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")


@dataclass
class Console:
    """Server-side state shared by every tab."""

    results_dir: Path
    live: LiveRun = field(default_factory=LiveRun)
    motion: dict[str, Any] = field(default_factory=lambda: {
        "source": "seppenwoolde", "opts": {}, "duration_s": None, "label": "seppenwoolde"})
    uploads: dict[str, str] = field(default_factory=dict)  # display name -> path
    #: ``udp://HOST:PORT`` of the I/O box runs go to (None: the twin)
    io_url: str | None = None
    #: valve map TOML for the cascaded controller on the box (None: identify)
    valves_path: str | None = None

    @property
    def plant_label(self) -> str:
        """What runs go to, as the header shows it."""
        return (f"plant: I/O box {self.io_url}" if self.io_url else
                "plant: digital twin (default rig)")

    def new_run_dir(self) -> Path:
        """A fresh folder ``run-YYYYmmdd-HHMMSS[-k]`` in the results folder."""
        stamp = _dt.datetime.now().strftime("run-%Y%m%d-%H%M%S")
        path = self.results_dir / stamp
        k = 1
        while path.exists():
            k += 1
            path = self.results_dir / f"{stamp}-{k}"
        return path

    def runs(self) -> list[dict[str, Any]]:
        """Past runs (folders with a summary.json), newest first."""
        out = []
        if not self.results_dir.is_dir():
            return out
        for d in sorted(self.results_dir.iterdir(), reverse=True):
            s = d / "summary.json"
            if not (d.is_dir() and s.is_file()):
                continue
            try:
                summary = json.loads(s.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                continue
            trials = summary.get("trials") or []
            ended = ("fault" if (summary.get("fault") or {}).get("detected") else
                     (summary.get("stopped") or {}).get("action") or "complete")
            out.append({"name": d.name, "controller": summary.get("controller"),
                        "ilc": summary.get("ilc"), "trials": len(trials),
                        "last_rms_mm": round(trials[-1]["rms_mm"], 4) if trials else None,
                        "ended": ended, "report": (d / "report.html").is_file(),
                        "motion": summary.get("motion")})
        return out


def _line(name: str, data: list, color: str | None = None, dashed: bool = False,
          width: float = 1.2) -> dict[str, Any]:
    s: dict[str, Any] = {"name": name, "type": "line", "data": data, "showSymbol": False,
                         "lineStyle": {"width": width, "type": "dashed" if dashed else "solid"},
                         "animation": False}
    if color:
        s["itemStyle"] = {"color": color}
        s["lineStyle"]["color"] = color
    return s


def _chart(title: str, ylabel: str, series: list[dict[str, Any]], *, xlabel: str = "t [s]",
           log: bool = False) -> dict[str, Any]:
    return {"animation": False, "title": {"text": title, "textStyle": {"fontSize": 12}},
            "tooltip": {"trigger": "axis"}, "legend": {"top": 0, "right": 0,
                                                       "textStyle": {"fontSize": 10}},
            "grid": {"left": 55, "right": 15, "top": 35, "bottom": 35},
            "xAxis": {"type": "value", "name": xlabel, "nameLocation": "middle",
                      "nameGap": 22, "scale": True},
            "yAxis": {"type": "log" if log else "value", "name": ylabel, "scale": True},
            "series": series}


def build(console: Console, token: str | None = None) -> None:
    """Define the pages and routes of the console on NiceGUI's app."""
    from fastapi import HTTPException
    from fastapi.responses import FileResponse
    from nicegui import app, ui

    from tumourmimic.console.access import TokenMiddleware

    if token:
        app.add_middleware(TokenMiddleware, token=token)
    app.on_shutdown(lambda: console.live.shutdown())

    @app.get("/files/{run_name}/{file_name}")
    def _file(run_name: str, file_name: str) -> FileResponse:
        if not (_RUN_NAME.match(run_name) and _RUN_NAME.match(file_name)):
            raise HTTPException(404)
        path = console.results_dir / run_name / file_name
        if not path.is_file():
            raise HTTPException(404)
        return FileResponse(path, filename=file_name if path.suffix not in
                            (".png", ".html") else None)

    @ui.page("/")
    def _index() -> None:
        ui.navigate.to("/motion")

    ui.page("/motion", title="tumourmimic: motion")(lambda: _motion_page(console))
    ui.page("/run", title="tumourmimic: run")(lambda: _run_page(console))
    ui.page("/results", title="tumourmimic: results")(lambda: _results_page(console))

    @ui.page("/results/{name}", title="tumourmimic: run results")
    def _result(name: str) -> None:
        _result_page(console, name)


def _header(console: Console, current: str) -> None:
    """The header of every page: the page links and the plant."""
    from nicegui import ui

    with ui.header().classes("items-center bg-slate-800 q-py-sm"):
        ui.label("tumourmimic console").classes("text-lg text-bold q-mr-lg")
        for path, label in (("/motion", "Motion"), ("/run", "Run"),
                            ("/results", "Results")):
            link = ui.link(label, path).classes("text-white q-mx-sm text-base")
            link.props(f'id="nav-{label.lower()}"')
            if path == current:
                link.classes("text-bold underline")
        ui.space()
        ui.label(console.plant_label).props('id="plant"').classes(
            "text-sm text-slate-300")


def _motion_page(console: Console) -> None:
    """The Motion page: the motion, its reference and the feasibility check."""
    from nicegui import ui

    from tumourmimic.console.motion_check import check_motion
    from tumourmimic.errors import TumourMimicError

    _header(console, "/motion")
    m = console.motion
    opts = m["opts"]
    with ui.row().classes("w-full no-wrap items-start"):
        with ui.card().classes("w-80"):
            ui.label("Motion").classes("text-h6")
            # A field (ui.select, ui.number) is named on the page by Quasar's ``for``
            # prop, the id of its input: NiceGUI sets ``for`` to its own ``ng-N``, and
            # an ``id`` prop does not reach the page (NiceGUI 4).
            choices = list(MODELS) + list(console.uploads)
            source = ui.select(choices, value=m["label"] if m["label"] in choices
                               else "seppenwoolde", label="source").props(
                'for="motion-source"').classes("w-full")
            period = ui.number("period [s]", value=float(opts.get("period", 4.0)),
                               min=0.5, max=20, step=0.1, format="%.2f").props(
                'for="motion-period"').classes("w-full")
            shape = ui.number("shape n (seppenwoolde)", value=float(opts.get("shape", 2)),
                              min=1, max=6, step=1).classes("w-full")
            amp = [ui.number(f"{a} peak-to-peak [mm]", value=float(v), min=0, max=40,
                             step=0.5).props(f'for="motion-amp-{a}"').classes("w-full")
                   for a, v in zip(AXES, (opts.get("amplitude") or "2,4,12").split(","),
                                   strict=True)]
            start = ui.number("trace start [s]", value=float(opts.get("start", 0.0)),
                              min=0, step=1).classes("w-full")
            duration = ui.number("trace duration [s]", value=m["duration_s"] or 60.0,
                                 min=1, step=1).classes("w-full")
            ui.label("Upload a trace (.csv/.tsv with a header, IntERAct .txt, "
                     "Varian RPM .vxp)").classes("text-sm q-mt-md")
            upload = ui.upload(auto_upload=True, max_file_size=50_000_000).props(
                'id="motion-upload" accept=".csv,.tsv,.txt,.vxp"').classes("w-full")
            upload_msg = ui.label("").props('id="upload-message"').classes("text-sm")
        with ui.column().classes("grow"):
            verdict = ui.label("").props('id="feasibility"').classes("text-h6")
            problems = ui.column().props('id="violations"')
            chart = ui.echart(_chart("reference of the run", "mm", [])).classes(
                "w-full h-96").props('id="motion-chart"')
            notes = ui.label("").classes("text-sm text-slate-600")

    def current() -> tuple[str, dict[str, Any], float | None]:
        label = source.value
        if label in console.uploads:
            o = {"start": f"{start.value:g}"}
            return console.uploads[label], o, float(duration.value)
        o = {"period": f"{period.value:g}",
             "amplitude": ",".join(f"{a.value:g}" for a in amp)}
        if label == "seppenwoolde":
            o["shape"] = f"{shape.value:g}"
        return label, o, None

    def check() -> None:
        label = source.value
        src, o, dur = current()
        is_model = label not in console.uploads
        for w in (period, shape, *amp):
            w.set_enabled(is_model)
        shape.set_enabled(label == "seppenwoolde")
        for w in (start, duration):
            w.set_enabled(not is_model)
        try:
            res = check_motion(src, o, duration_s=dur)
        except TumourMimicError as err:
            verdict.set_text(f"cannot use this motion: {err}")
            verdict.classes(replace="text-h6 text-red-700")
            problems.clear()
            return
        console.motion = {"source": src, "opts": o, "duration_s": dur, "label": label}
        t = res.t_s.tolist()
        series = [_line(a, [[x, float(y)] for x, y in zip(t, res.position_mm[:, i],
                                                          strict=True)], _COLORS[i])
                  for i, a in enumerate(AXES)]
        areas = [[{"xAxis": v["t_start_s"], "name": f"{v['axis']} {v['kind']}"},
                  {"xAxis": max(v["t_end_s"], v["t_start_s"] + 0.01)}]
                 for v in res.violations]
        if areas:
            series[0]["markArea"] = {"itemStyle": {"color": "rgba(220,0,0,0.18)"},
                                     "data": areas}
        chart.options.clear()
        chart.options.update(_chart(f"reference of the run: {res.description}",
                                    "position [mm]", series))
        chart.update()
        problems.clear()
        if res.report.feasible:
            verdict.set_text("feasible: yes, the rig can perform this motion")
            verdict.classes(replace="text-h6 text-green-700")
        else:
            verdict.set_text(f"NOT feasible: {len(res.violations)} violation(s) "
                             "(shaded red on the plot)")
            verdict.classes(replace="text-h6 text-red-700")
            with problems:
                for line in res.report.problems[:12]:
                    ui.label(line).classes("text-red-700 text-sm")
        notes.set_text("times from the start of the run: lead-in, one trial, lead-out. "
                       + " ".join(res.notes))

    async def on_upload(e: Any) -> None:
        updir = console.results_dir / "uploads"
        updir.mkdir(parents=True, exist_ok=True)
        name = Path(e.file.name).name or "trace.csv"
        safe = re.sub(r"[^A-Za-z0-9_.-]", "_", name)
        path = updir / safe
        await e.file.save(path)
        try:
            res = check_motion(str(path), {}, duration_s=None)
        except TumourMimicError as err:
            path.unlink(missing_ok=True)
            upload_msg.set_text(f"upload refused: {err}")
            upload_msg.classes(replace="text-sm text-red-700")
            ui.notify(f"upload refused: {err}", type="negative")
            upload.reset()
            return
        label = f"trace: {safe}"
        console.uploads[label] = str(path)
        upload_msg.set_text(f"loaded {safe}")
        upload_msg.classes(replace="text-sm text-green-700")
        if res.source_duration_s:
            start.value = 0.0
            duration.value = round(min(60.0, res.source_duration_s), 3)
        source.set_options(list(MODELS) + list(console.uploads), value=label)
        upload.reset()
        check()

    upload.on_upload(on_upload)
    for w in (source, period, shape, *amp, start, duration):
        w.on_value_change(lambda _e: check())
    check()


def _run_page(console: Console) -> None:
    """The Run page: the run's settings, its buttons and the live plots."""
    from nicegui import ui

    from tumourmimic.twin.faults import FAULT_NAMES

    _header(console, "/run")
    live = console.live
    with ui.row().classes("w-full items-center"):
        banner = ui.label("").props('id="banner"').classes(
            "w-full text-white text-bold q-pa-sm")
    with ui.row().classes("w-full no-wrap items-start"):
        with ui.card().classes("w-72"):
            ui.label("Run on the I/O box" if console.io_url else "Run on the twin"
                     ).classes("text-h6")
            ui.label().bind_text_from(console, "motion",
                                      lambda m: f"motion: {m['label']}").classes(
                "text-sm")
            controller = ui.select(["cascaded", "pid"], value="cascaded",
                                   label="controller").classes("w-full")
            ilc = ui.select(["heuristic", "norm-optimal", "off"], value="heuristic",
                            label="ILC").classes("w-full")
            trials = ui.number("trials", value=3, min=1, max=1000, step=1,
                               format="%d").props('for="run-trials"').classes("w-full")
            seed = ui.number("seed", value=0, min=0, step=1, format="%d").classes(
                "w-full")
            noise = ui.checkbox("sensor noise", value=True)
            mismatch = ui.checkbox("parameter mismatch", value=True)
            fault = ui.select(["none", *FAULT_NAMES], value="none",
                              label="inject a fault (twin)").classes("w-full")
            fault_t = ui.number("fault at t [s] (empty: 2 s after the lead-in)",
                                value=None, min=0).classes("w-full")
            if console.io_url:
                # the box is the plant: its noise, mismatch and faults are set where it
                # runs ('twin serve --seed/--no-noise/--fault'), not here
                for w in (noise, mismatch, fault, fault_t):
                    w.set_enabled(False)
                ui.label("noise, mismatch and faults belong to the box; a wall-clock "
                         "box runs in real time whatever the display speed").classes(
                    "text-xs text-slate-600")
            speed = ui.select(list(SPEEDS), value="real time (1x)",
                              label="display speed").props('for="run-speed"').classes(
                "w-full")
            with ui.row():
                start_b = ui.button("Start", color="green").props('id="run-start"')
                pause_b = ui.button("Pause after trial").props('id="run-pause"')
                stop_b = ui.button("Stop", color="orange").props('id="run-stop"')
            estop_b = ui.button("E-STOP", color="red").props(
                'id="run-estop" size="xl"').classes("w-full q-mt-md")
            status = ui.label("").props('id="run-status"').classes("text-sm q-mt-sm")
            livevals = ui.label("").props('id="run-live"').classes("text-sm font-mono")
            done_link = ui.column()
        with ui.column().classes("grow"):
            with ui.grid(columns=2).classes("w-full"):
                pos = [ui.echart(_chart(f"{a}: reference, true, measured", "mm", []))
                       .classes("h-56").props(f'id="live-{a}"') for a in AXES]
                err_c = ui.echart(_chart("error true - reference", "mm", [])).classes(
                    "h-56").props('id="live-error"')
                p_c = ui.echart(_chart("chamber pressures (measured)", "bar gauge", []))
                p_c.classes("h-56")
                u_c = ui.echart(_chart("valve commands", "u [-1, 1]", [])).classes("h-56")
                ilc_c = ui.echart(_chart("learning curve (true state)", "mm", [],
                                         xlabel="trial", log=True)).classes("h-56")
                ilc_c.props('id="live-ilc"')

    def start() -> None:
        if live.busy:
            ui.notify("a run is under way", type="warning")
            return
        m = console.motion
        faults: tuple[str, ...] = ()
        if fault.value != "none":
            f = str(fault.value)
            if fault_t.value is not None:
                f += f"@{float(fault_t.value):g}"
            faults = (f,)
        try:
            n = int(trials.value or 0)
            if n < 1:
                raise ValueError
        except (TypeError, ValueError):
            ui.notify("trials: give a whole number >= 1", type="negative")
            return
        out = console.new_run_dir()
        req = RunRequest(source=m["source"], motion_opts=dict(m["opts"]),
                         duration_s=m["duration_s"], controller=str(controller.value),
                         ilc=str(ilc.value), trials=n, seed=int(seed.value or 0),
                         sensor_noise=bool(noise.value), mismatch=bool(mismatch.value),
                         faults=faults, speed=SPEEDS[speed.value], out_dir=str(out),
                         io_url=console.io_url, valves_path=console.valves_path)
        live.start(req)

    def pause() -> None:
        live.command("resume" if live.state.paused else "pause")

    start_b.on_click(start)
    pause_b.on_click(pause)
    stop_b.on_click(lambda: live.command("stop"))
    estop_b.on_click(lambda: live.command("estop"))
    shown: dict[str, Any] = {"done": None, "chunks": -1}

    def refresh() -> None:
        s = live.state.snapshot()
        status.set_text(f"status: {s['status']}" + (f" ({s['error']})" if s["error"]
                                                     and s["error"] not in s["status"]
                                                     else ""))
        start_b.set_enabled(not s["running"])
        pause_b.set_enabled(s["running"])
        stop_b.set_enabled(s["running"])
        pause_b.set_text("Resume" if s["paused"] else "Pause after trial")
        text = s["banner"]
        banner.set_text(text)
        banner.set_visibility(bool(text))
        banner.classes(replace="w-full text-white text-bold q-pa-sm " + (
            "bg-red-700" if text else ""))
        h = s["history"]
        if h is not None and s["chunks"] != shown["chunks"]:
            shown["chunks"] = s["chunks"]
            t = h["t"]
            names = ("1A", "1B", "2A", "2B", "3A", "3B")

            def xy(y: Any) -> list:
                return np.column_stack((t, y)).round(4).tolist()

            # a box without the evaluation channel: no true state, the sensors only
            sensors_only = (s["plant"] or {}).get("scored_on") == "sensors"
            for i, chart in enumerate(pos):
                chart.options["series"] = [
                    _line("reference", xy(h["r_ref"][:, i]), "#444444", dashed=True),
                    *([] if sensors_only else
                      [_line("true", xy(h["r_true"][:, i]), _COLORS[i])]),
                    _line("measured", xy(h["r_meas"][:, i]), "#9467bd", width=0.8)]
                if sensors_only:
                    chart.options["title"]["text"] = (f"{AXES[i]}: reference, measured "
                                                      "(no true state from the box)")
                chart.update()
            err = h["r_true"] - h["r_ref"]
            err_c.options["series"] = [_line(a, xy(err[:, i]), _COLORS[i])
                                       for i, a in enumerate(AXES)]
            if sensors_only:
                err_c.options["title"]["text"] = "error measured - reference (sensors)"
                ilc_c.options["title"]["text"] = "learning curve (sensors)"
            err_c.update()
            p_c.options["series"] = [_line(nm, xy(h["p_bar"][:, j]))
                                     for j, nm in enumerate(names)]
            p_c.update()
            u_c.options["series"] = [_line(nm, xy(h["u"][:, j]), width=0.8)
                                     for j, nm in enumerate(names)]
            u_c.update()
            e3 = float(np.linalg.norm(err[-1]))
            where = (f"trial {s['trial']}" if s["piece"] == "trial" else s["piece"])
            # the lag of the last chunk, while chunks still come (not while the
            # worker writes the results)
            lag = ("" if s["lag_s"] is None or s["status"] != "running" else
                   f", display lag {s['lag_s'] * 1e3:.0f} ms")
            basis = " (sensors)" if sensors_only else ""
            livevals.set_text(f"t = {t[-1]:.2f} s, {where}, |e|{basis} = {e3:.3f} mm, "
                              f"CC = {h['r_true'][-1, 2]:.2f} mm{lag}")
        if s["trials"]:
            ilc_c.options["series"] = [
                _line("RMS 3D", [[r["trial"], r["rms_mm"]] for r in s["trials"]]),
                _line("max 3D", [[r["trial"], r["max_mm"]] for r in s["trials"]])]
            for ser in ilc_c.options["series"]:
                ser["showSymbol"] = True
            ilc_c.update()
        if s["summary"] is not None and shown["done"] != s["out_dir"]:
            shown["done"] = s["out_dir"]
            done_link.clear()
            with done_link:
                name = Path(s["out_dir"]).name
                ui.link(f"results of {name}", f"/results/{name}").props(
                    'id="run-results-link"')

    ui.timer(0.3, refresh)


def _results_page(console: Console) -> None:
    """The Results page: the runs in the results folder."""
    from nicegui import ui

    _header(console, "/results")
    ui.label(f"results folder: {console.results_dir.resolve()}").classes("text-sm")
    rows = console.runs()
    if not rows:
        ui.label("no runs yet")
        return
    cols = [{"name": k, "label": k.replace("_", " "), "field": k}
            for k in ("name", "motion", "controller", "ilc", "trials", "last_rms_mm",
                      "ended", "report")]
    table = ui.table(columns=cols, rows=rows, row_key="name").classes("w-full")
    table.props('id="results-table"')
    table.on("rowClick", lambda e: ui.navigate.to(f"/results/{e.args[1]['name']}"))
    with ui.column():
        for r in rows:
            ui.link(r["name"], f"/results/{r['name']}").props(
                f'id="open-{r["name"]}"').classes("text-sm")



def _result_page(console: Console, name: str) -> None:
    """One run's page: metrics, the QA record, files and figures."""
    from nicegui import run, ui

    from tumourmimic.errors import TumourMimicError

    _header(console, "/results")
    d = console.results_dir / name
    if not (_RUN_NAME.match(name) and (d / "summary.json").is_file()):
        ui.label(f"no run {name!r} in the results folder").classes("text-red-700")
        return
    summary = json.loads((d / "summary.json").read_text(encoding="utf-8"))
    ui.label(f"{name}: {summary.get('controller')} controller, ILC {summary.get('ilc')}"
             ).classes("text-h6")
    ui.label(f"motion: {summary.get('motion')}").classes("text-sm")
    ui.label(f"error basis: {summary.get('error_basis')}").classes("text-sm")
    from tumourmimic.console.worker import _banner

    b = _banner(summary)
    if b:
        ui.label(b).classes("w-full bg-red-700 text-white text-bold q-pa-sm")
    trials = summary.get("trials") or []
    rows = [{"trial": t["trial"], "rms_mm": round(t["rms_mm"], 4),
             "max_mm": round(t["max_mm"], 4),
             **{f"rms_{a}": round(t["rms_axis_mm"][a], 4) for a in AXES}}
            for t in trials]
    if rows:
        ui.table(columns=[{"name": k, "label": k, "field": k} for k in rows[0]],
                 rows=rows).props('id="metrics-table"')
    else:
        ui.label("no completed trial")
    with ui.row().classes("items-center q-my-md"):
        qa_link = ui.column()
        tol_mm = ui.number("tolerance [mm]", value=0.5, min=0.01, step=0.1)
        tol_ms = ui.number("tolerance [ms]", value=100, min=0, step=10)
        make = ui.button("make the QA record (HTML and PDF)").props('id="qa-make"')
        qa_msg = ui.label("")

    def show_links() -> None:
        qa_link.clear()
        with qa_link, ui.row():
            for f in ("report.html", "report.pdf"):
                if (d / f).is_file():
                    ui.link(f"QA record ({f.split('.')[1].upper()})", f"/files/{name}/{f}",
                            new_tab=True).props(f'id="qa-{f.split(".")[1]}"')

    async def make_report() -> None:
        from tumourmimic.report.qa import report_run

        make.set_enabled(False)
        qa_msg.set_text("writing ...")
        try:
            for f in ("report.html", "report.pdf"):
                qa = await run.io_bound(report_run, d, d / f,
                                        tolerance_mm=float(tol_mm.value or 0.5),
                                        tolerance_ms=float(tol_ms.value or 0.0))
            qa_msg.set_text(f"{qa.verdict}: pass rate "
                            f"{qa.pass_rate_percent or 0:.2f} %")
        except (TumourMimicError, ValueError) as err:
            qa_msg.set_text(f"no QA record: {err}")
        make.set_enabled(True)
        show_links()

    make.on_click(make_report)
    show_links()
    ui.label("Files").classes("text-h6")
    with ui.row():
        for f in sorted(p.name for p in d.iterdir() if p.is_file()
                        and not p.name.startswith(".")):
            ui.link(f, f"/files/{name}/{f}").props(f'id="file-{f.replace(".", "-")}"')
    for fig in ("tracking.png", "error.png", "convergence.png", "pneumatics.png"):
        if (d / fig).is_file():
            ui.image(f"/files/{name}/{fig}").classes("w-full max-w-4xl")


def serve(results_dir: str | Path, *, host: str = "127.0.0.1", port: int = 8050,
          token: str | None = None, io_url: str | None = None,
          valves_path: str | None = None) -> None:
    """Build the console and serve it until interrupted (runs on the box at ``io_url``)."""
    from nicegui import ui

    results = Path(results_dir)
    results.mkdir(parents=True, exist_ok=True)
    console = Console(results, io_url=io_url, valves_path=valves_path)
    build(console, token)
    ui.run(host=host, port=port, reload=False, show=False, title="tumourmimic console",
           favicon=None, show_welcome_message=False, uvicorn_logging_level="warning",
           # a busy machine may take a while to connect: reload a page only after 30 s
           reconnect_timeout=30.0)


__all__ = ["Console", "build", "serve"]
