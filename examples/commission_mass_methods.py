"""The moving mass from the pressure steps against the mass from the modulated slides.

For every commissioning folder ``DIR/seed_*`` that ``commission_eight_twins.py`` made
(twins with their evaluation-only ``truth.toml``), calibrates the records twice: as
recorded (the mass from the ``oscillation`` records) and without the ``oscillation``
records (the mass from the pressure steps, the fit before the oscillation existed).
Prints one Markdown table of the signed mass error per cylinder and method, and every
toleranced parameter that misses its tolerance with either. Usage::

    PYTHONPATH=src python3 examples/commission_mass_methods.py --out /tmp/eight

The truth is read only to print the errors; neither fit sees it.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from tumourmimic.commission.calibrate import calibrate, compare_with_truth
from tumourmimic.commission.records import read_commission, read_truth


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path)
    args = ap.parse_args()
    rows = ["| seed | method | mass 1 | mass 2 | mass 3 | outside tolerance | fit time |",
            "|---|---|---|---|---|---|---|"]
    for d in sorted(args.out.glob("seed_*")):
        if not (d / "commission.h5").is_file() or (truth := read_truth(d)) is None:
            continue
        data = read_commission(d)
        for label, records in (
                ("pressure steps", [r for r in data.records if r.kind != "oscillation"]),
                ("modulated slide", data.records)):
            t0 = time.perf_counter()
            cal = calibrate(records, data.nominal, data.dt_s)
            wall = time.perf_counter() - t0
            errors, ok, _ = compare_with_truth(cal, *truth)
            cells = []
            for i in range(3):
                key = f"cylinder_{i + 1}.reduced_mass_kg"
                e = errors.get(key)
                txt = "not fitted" if e is None else f"{e * 100:+.1f} %"
                cells.append(txt if ok.get(key) else f"**{txt}**")
            bad = [f"{k} ({errors[k] * 100:+.1f} %)" if errors.get(k) is not None else
                   f"{k} (not fitted)" for k, v in ok.items() if not v]
            rows.append(f"| {d.name.removeprefix('seed_')} | {label} | " + " | ".join(cells)
                        + f" | {', '.join(bad) or '-'} | {wall:.0f} s |")
            print(rows[-1], flush=True)
    text = "\n".join(rows)
    (args.out / "mass_methods.md").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
