"""Kernel-only benchmark, fixed and adaptive stepping: median of N after a warm-up. One JSON line per mode and cycle.

    python bench/bench_kernel.py [--vehicle vehicles/hd16t.yaml] [--cycles ftp75,udds] [--repeat 7] [--modes fixed,adaptive]
                                 [--fastsim-python /path/to/venv-with-fastsim/bin/python]

Each line gives the kernel's wall time (median and min), ns per fine step, kernel steps taken,
simulated seconds per wall second, and the run's fuel, shift count and tracking; adaptive lines
also give their fuel difference from the fixed step in the same session. With ``--fastsim-python``
the FASTSim 3.1 lines of ``bench/bench_fastsim.py`` follow, measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

from hdpt.compile import compile_run
from hdpt.config import load_cycle, load_schedule, load_vehicle
from hdpt.sim import kernel as K
from hdpt.sim.layout import A, S, log_width
from hdpt.sim.run import EVENT_CAPACITY, initial_state

ROOT = Path(__file__).resolve().parents[1]


def bench(vehicle, cycle, schedule, *, dt_ms: float, adaptive: bool, dt_long_ms: float, repeat: int, log_rate_hz: float) -> dict:
    c = compile_run(vehicle, cycle, schedule, dt_s=dt_ms / 1e3, log_rate_hz=log_rate_hz, adaptive=adaptive, dt_long_s=dt_long_ms / 1e3)
    P = c.params
    rows = c.n_steps // P.log_every + 1
    times = []
    for _i in range(repeat + 1):  # the first call is the warm-up (JIT load)
        x, s, acc = initial_state(c)
        log = np.empty((rows, log_width(len(c.clutch_names))))
        ev = np.zeros((EVENT_CAPACITY, K.EV_COLS))
        w = np.zeros(log_width(len(c.clutch_names)))
        t0 = time.perf_counter()
        status = K.run_segment(P, x, s, acc, 0, c.n_steps, log, ev, w)
        times.append(time.perf_counter() - t0)
        assert status == K.OK, status
    med = statistics.median(times[1:])
    sim_s = c.n_steps * P.dt_s
    return {
        "bench": "kernel",
        "mode": "adaptive" if adaptive else "fixed",
        "cycle": cycle.name,
        "dt_ms": dt_ms,
        "dt_long_ms": dt_long_ms if adaptive else None,
        "fine_steps": c.n_steps,
        "kernel_steps": int(s[S.steps]),
        "log_rate_hz": log_rate_hz,
        "median_s": round(med, 5),
        "min_s": round(min(times[1:]), 5),
        "warmup_s": round(times[0], 4),
        "ns_per_kernel_step": round(med / int(s[S.steps]) * 1e9, 1),
        "sim_s_per_wall_s": round(sim_s / med),
        "fuel_kg": round(float(acc[A.fuel_kg]), 6),
        "shifts": int(acc[A.shifts]),
        "speed_error_rms_mps": round(float(np.sqrt(acc[A.err_sq] / acc[A.time_s])), 4),
        "trace_violation_s": round(float(acc[A.viol_s]), 3),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--vehicle", default=str(ROOT / "vehicles/hd16t.yaml"))
    ap.add_argument("--cycles", default="ftp75,udds")
    ap.add_argument("--schedule", default=str(ROOT / "schedules/baseline_engine_speed.yaml"))
    ap.add_argument("--dt-ms", type=float, default=1.0)
    ap.add_argument("--dt-long-ms", type=float, default=50.0)
    ap.add_argument("--modes", default="fixed,adaptive")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--log-rate-hz", type=float, default=0.0, help="0 = no log rows (kernel alone)")
    ap.add_argument("--fastsim-python", help="a Python with fastsim installed (bench/requirements-fastsim.txt): its lines follow, same session")
    a = ap.parse_args()
    vehicle, schedule = load_vehicle(a.vehicle), load_schedule(a.schedule)
    for name in a.cycles.split(","):
        cycle = load_cycle(str(ROOT / "cycles" / f"{name}.yaml"))
        fixed = None
        for mode in a.modes.split(","):
            r = bench(vehicle, cycle, schedule, dt_ms=a.dt_ms, adaptive=mode == "adaptive", dt_long_ms=a.dt_long_ms, repeat=a.repeat, log_rate_hz=a.log_rate_hz)
            if mode == "fixed":
                fixed = r
            elif fixed is not None:
                r["fuel_vs_fixed_pct"] = round((r["fuel_kg"] / fixed["fuel_kg"] - 1) * 100, 4)
                r["speedup_vs_fixed"] = round(fixed["median_s"] / r["median_s"], 2)
            print(json.dumps(r), flush=True)
    if a.fastsim_python:
        import subprocess
        import sys

        cycles = [name if name == "udds" else str(ROOT / "cycles" / f"{name}.yaml") for name in a.cycles.split(",")]
        p = subprocess.run([a.fastsim_python, str(ROOT / "bench" / "bench_fastsim.py"), "--cycles", *cycles], capture_output=True, text=True)
        sys.stdout.write(p.stdout)
        if p.returncode != 0:
            sys.stderr.write(p.stderr)


if __name__ == "__main__":
    main()
