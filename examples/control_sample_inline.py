"""Does inlining the control sample into a compiled loop cost or save time?

``control.sample.control_sample`` is declared ``inline="always"``: numba copies its body
into the compiled loops that call it (``experiment.closed_loop._run``). This script times
a compiled loop of control samples (cascaded controller and supervisor, readings and
references recorded from a closed-loop run) twice, alternating: once calling the inlined
helper, once a plain (not inlined) compilation of the same function. Median CPU time of
the thread per sample (``time.thread_time``: time spent waiting for a core on a loaded
machine does not count), in us, over ``--repeats`` runs of each; quote the machine and
its load (printed).

    PYTHONPATH=src python3 examples/control_sample_inline.py [--repeats 7]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numba as nb
import numpy as np

from tumourmimic.control import sample as cs
from tumourmimic.control import supervisor as sv
from tumourmimic.control.parameters import load_controller_params
from tumourmimic.control.tuning import default_motion_flag
from tumourmimic.experiment.closed_loop import ClosedLoop, identify_on_twin, make_controller
from tumourmimic.rig import kinematics, load_rig
from tumourmimic.rig.mismatch import ParameterMismatch, apply_mismatch

_plain = nb.njit(cache=False, _nrt=False)(cs.control_sample.py_func)


def _make_loop(sample):
    @nb.njit(cache=False, _nrt=False)
    def loop(kind, state, params, table, sv_state, sv_params, sensors_rec, ref, u, diag,
             sensors_out, u_out, diag_out, dt):
        tripped = False
        for k in range(ref.shape[0]):
            tripped = sample(kind, state, params, table, True, sv_state, sv_params, k * dt,
                             tripped, sensors_rec[k], ref[k], u, diag, k, sensors_out,
                             u_out, diag_out)
        return tripped
    return loop


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--seconds", type=float, default=8.0)
    args = ap.parse_args()
    nominal = load_rig()
    true = apply_mismatch(nominal, ParameterMismatch(), 0)
    settings = load_controller_params()
    valve_map = identify_on_twin(true, nominal).valve_map
    dt = settings.rates.dt_s
    t = np.arange(round(args.seconds / dt)) * dt
    x_flag = kinematics.cylinder_flag_from_end_effector(default_motion_flag(t), nominal.geometry)
    ctrl = make_controller("cascaded", nominal, settings, valve_map)
    cl = ClosedLoop(true, ctrl, seed=0, nominal=nominal, supervise=True)
    cl.restart(x_flag[0, 0])
    seen: dict[str, np.ndarray] = {}

    def keep(k0: int, k1: int, arrays: dict[str, np.ndarray]) -> bool:
        seen.update(arrays)
        return False

    rec = cl.run(x_flag, on_chunk=keep)
    n = rec.u.shape[0]
    sensors_rec = np.ascontiguousarray(seen["sensors"][:n])
    ref = np.ascontiguousarray(x_flag.transpose(1, 0, 2)[:n])
    loops = {"inlined": _make_loop(cs.control_sample), "called": _make_loop(_plain)}
    times: dict[str, list[float]] = {name: [] for name in loops}
    sv_params = sv.pack_supervisor_params(nominal, dt)
    for _ in range(args.repeats + 1):  # the first round compiles
        for name, loop in loops.items():
            c = make_controller("cascaded", nominal, settings, valve_map)
            c.reset(sensors_rec[0])
            sv_state = sv.new_supervisor_state()
            sv.supervisor_reset(sv_state, sv_params, sensors_rec[0])
            outs = (np.empty_like(sensors_rec), np.empty((n, 6)), np.zeros((n, c.diag.size)))
            t0 = time.thread_time()
            loop(0, c.state, c.param_vector, c.table, sv_state, sv_params, sensors_rec, ref,
                 np.zeros(6), np.zeros(c.diag.size), *outs, dt)
            times[name].append((time.thread_time() - t0) / n * 1e6)
    load = os.getloadavg()
    for name, ts in times.items():
        print(f"{name}: median CPU {statistics.median(ts[1:]):.3f} us per sample "
              f"({', '.join(f'{x:.3f}' for x in ts[1:])}); load {load[0]:.2f}")


if __name__ == "__main__":
    main()
