"""``tumourmimic report RESULTS_DIR``: the QA record of a run as PDF or HTML."""

from __future__ import annotations

from pathlib import Path

import click

from tumourmimic.cli.types import Number
from tumourmimic.errors import ResultsFileError
from tumourmimic.io import strict_json
from tumourmimic.report.qa_tolerances import (
    DEFAULT_MIN_PASS_RATE,
    DEFAULT_TOLERANCE_MM,
    DEFAULT_TOLERANCE_MS,
)


@click.command("report")
@click.argument("results_dir", metavar="RESULTS_DIR")
@click.option("--tolerance-mm", type=Number(0.0, None, min_open=True, unit="mm"),
              default=DEFAULT_TOLERANCE_MM, show_default=True,
              help="Distance tolerance of the gamma-style test, mm.")
@click.option("--tolerance-ms", type=Number(0.0, None, unit="ms"),
              default=DEFAULT_TOLERANCE_MS, show_default=True,
              help="Time tolerance of the gamma-style test, ms.")
@click.option("--min-pass-rate", type=Number(0.0, 100.0, unit="%"),
              default=DEFAULT_MIN_PASS_RATE, show_default=True,
              help="3D gamma pass rate needed for PASS, percent.")
@click.option("--out", "out_path", metavar="report.pdf|report.html",
              help="The record to write (default RESULTS_DIR/report.pdf).")
@click.option("--json", "as_json", is_flag=True, help="Print the numbers as one JSON object.")
def report(results_dir: str, tolerance_mm: float, tolerance_ms: float, min_pass_rate: float,
           out_path: str | None, as_json: bool) -> None:
    """Write the QA record of the run in RESULTS_DIR (from `tumourmimic run --out`).

    The record identifies motion, rig, software and settings (with their SHA-256), gives
    per axis the mean, SD, RMS, max and 1st/99th percentile of the error on the twin's
    true state, the gamma-style pass rate (a reference sample passes when the true path
    comes within --tolerance-mm of it within --tolerance-ms) and PASS or FAIL.
    """
    from tumourmimic.report.qa import compute_qa, load_run, write_report

    out = Path(out_path) if out_path is not None else Path(results_dir) / "report.pdf"
    if out.suffix.lower() not in (".pdf", ".html"):
        raise ResultsFileError(f"{str(out)!r}: the file name must end in .pdf or .html",
                               source="--out")
    if out.is_dir():
        raise ResultsFileError(f"{str(out)!r} is a directory", source="--out")
    qa = compute_qa(load_run(results_dir), tolerance_mm=tolerance_mm,
                    tolerance_ms=tolerance_ms, min_pass_rate=min_pass_rate)
    write_report(qa, out)
    if as_json:
        click.echo(strict_json.dumps({**qa.as_dict(), "written": str(out)}))
        return
    rate = "-" if qa.pass_rate_percent is None else f"{qa.pass_rate_percent:.2f} %"
    click.echo(f"{qa.verdict}: gamma pass rate {rate} ({tolerance_mm:g} mm, "
               f"{tolerance_ms:g} ms; required {min_pass_rate:g} %), "
               f"{qa.scored_samples} scored samples")
    for reason in qa.reasons:
        click.echo(f"  reason: {reason}")
    click.echo(f"  wrote {out}")
