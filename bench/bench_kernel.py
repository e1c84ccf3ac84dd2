"""Kernel-only benchmark, fixed and adaptive stepping: median of N after a warm-up. One JSON line per mode and cycle.

    python bench/bench_kernel.py [--vehicle vehicles/hd16t.yaml] [--cycles ftp75,udds] [--repeat 7] [--modes fixed,adaptive]
                                 [--fastsim-python /path/to/venv-with-fastsim/bin/python]

Each line gives the kernel's wall time (median and min), ns per fine step, kernel steps taken,
simulated seconds per wall second, and the run's fuel, shift count and tracking; adaptive lines
also give their fuel difference from the fixed step in the same session. With ``--fastsim-python``
FASTSim 3.1 runs the same cycle in its own interpreter (``bench/bench_fastsim.py --serve``), one run after
each timed adaptive run, and a FASTSim line follows each adaptive one with the throughput ratio hdpt /
FASTSim by the medians, by the fastest runs, and as the median of the ratios of neighbouring pairs (the
figure least moved by this machine's load changing between minutes).

The kernel runs as ``hdpt run`` runs it (``hdpt._aot.call``): the ahead-of-time extension when it was built
from these sources (``pip install .``, or ``python -m hdpt._aot_build hdpt`` in a checkout), else numba's
JIT, whose first call compiles for about a minute. Each line says which (``kernel``). The script
imports the hdpt of the checkout it sits in.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the checkout this script sits in, not whichever hdpt is installed

import numpy as np  # noqa: E402

from hdpt import _aot  # noqa: E402
from hdpt.compile import compile_run  # noqa: E402
from hdpt.config import load_cycle, load_schedule, load_vehicle  # noqa: E402
from hdpt.sim import kernel as K  # noqa: E402
from hdpt.sim.layout import A, S, log_width  # noqa: E402
from hdpt.sim.run import EVENT_CAPACITY, initial_state  # noqa: E402


def bench(vehicle, cycle, schedule, *, dt_ms: float, adaptive: bool, dt_long_ms: float, repeat: int, log_rate_hz: float, partner=None) -> dict:
    """Time the kernel ``repeat`` times after a warm-up; ``partner()``, if given, runs after each of them
    (FASTSim's run of the same cycle, interleaved) and its times come back in ``r["partner_times_s"]``."""
    c = compile_run(vehicle, cycle, schedule, dt_s=dt_ms / 1e3, log_rate_hz=log_rate_hz, adaptive=adaptive, dt_long_s=dt_long_ms / 1e3)
    P = c.params
    rows = c.n_steps // P.log_every + 1
    times, partner_times = [], []
    for _i in range(repeat + 1):  # the first call is the warm-up (JIT load)
        x, s, acc = initial_state(c)
        log = np.empty((rows, log_width(len(c.clutch_names))))
        ev = np.zeros((EVENT_CAPACITY, K.EV_COLS))
        w = np.zeros(log_width(len(c.clutch_names)))
        t0 = time.perf_counter()
        status = _aot.call(K.run_segment, P, x, s, acc, 0, c.n_steps, log, ev, w)  # as hdpt run calls it
        times.append(time.perf_counter() - t0)
        assert status == K.OK, status
        if partner is not None and _i > 0:
            partner_times.append(partner())
    med = statistics.median(times[1:])
    sim_s = c.n_steps * P.dt_s
    extra = {"times_s": times[1:], "partner_times_s": partner_times} if partner is not None else {}
    return (
        extra
        | {
            "bench": "kernel",
            "kernel": "ahead-of-time" if _aot.CALLS["native"] else "jit",  # the extension when built from these sources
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
    )


class FastsimPartner:
    """FASTSim in its own interpreter (``bench_fastsim.py --serve``), one run of a cycle per call."""

    def __init__(self, python: str, cycles: list[str]):
        import subprocess

        self.proc = subprocess.Popen(
            [python, str(ROOT / "bench" / "bench_fastsim.py"), "--serve", "--cycles", *cycles],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.stdin, self.stdout = self.proc.stdin, self.proc.stdout
        line = self.stdout.readline()
        if not line:
            raise SystemExit(f"bench_fastsim.py --serve did not start (exit {self.proc.wait()})")
        self.info = json.loads(line)
        if "error" in self.info:
            raise SystemExit(self.info["error"])

    def runner(self, index: int):
        def run() -> float:
            self.stdin.write(f"{index}\n")
            self.stdin.flush()
            return float(self.stdout.readline())

        return run

    def close(self) -> None:
        self.stdin.close()
        self.proc.wait()


def side_by_side(r: dict, fs: dict, fs_times: list[float]) -> dict:
    """FASTSim's line from the runs interleaved with ``r``'s, and the throughput ratio hdpt / FASTSim:
    of the medians, and the median of the ratios of each pair of neighbouring runs."""
    med = statistics.median(fs_times)
    pairs = [(r["fine_steps"] * r["dt_ms"] / 1e3 / a) / (fs["sim_s"] / b) for a, b in zip(r["times_s"], fs_times)]
    return {
        "bench": "fastsim",
        "interleaved_with": f"hdpt {r['mode']}",
        "cycle": fs["cycle"],
        "cycle_source": fs["cycle_source"],
        "points": fs["points"],
        "sim_s": fs["sim_s"],
        "walk_s_median": round(med, 6),
        "walk_s_min": round(min(fs_times), 6),
        "sim_s_per_wall_s": round(fs["sim_s"] / med),
        "repeats": len(fs_times),
        "hdpt_over_fastsim_by_medians": round(r["sim_s_per_wall_s"] / (fs["sim_s"] / med), 3),
        "hdpt_over_fastsim_median_of_pairs": round(statistics.median(pairs), 3),
        "hdpt_over_fastsim_by_fastest": round((r["fine_steps"] * r["dt_ms"] / 1e3 / r["min_s"]) / (fs["sim_s"] / min(fs_times)), 3),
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
    ap.add_argument(
        "--fastsim-python",
        help="a Python with fastsim installed (bench/requirements-fastsim.txt): FASTSim's runs of each cycle alternate with the adaptive ones",
    )
    a = ap.parse_args()
    vehicle, schedule = load_vehicle(a.vehicle), load_schedule(a.schedule)
    names = a.cycles.split(",")
    fastsim = None
    if a.fastsim_python:  # FASTSim ships UDDS; FTP-75 and the others come from hdpt's cycle files
        fastsim = FastsimPartner(a.fastsim_python, [n if n == "udds" else str(ROOT / "cycles" / f"{n}.yaml") for n in names])
    for i, name in enumerate(names):
        cycle = load_cycle(str(ROOT / "cycles" / f"{name}.yaml"))
        fixed = None
        for mode in a.modes.split(","):
            adaptive = mode == "adaptive"
            partner = fastsim.runner(i) if fastsim is not None and (adaptive or "adaptive" not in a.modes) else None
            r = bench(
                vehicle, cycle, schedule, dt_ms=a.dt_ms, adaptive=adaptive, dt_long_ms=a.dt_long_ms, repeat=a.repeat, log_rate_hz=a.log_rate_hz, partner=partner
            )
            if mode == "fixed":
                fixed = r
            elif fixed is not None:
                r["fuel_vs_fixed_pct"] = round((r["fuel_kg"] / fixed["fuel_kg"] - 1) * 100, 4)
                r["speedup_vs_fixed"] = round(fixed["median_s"] / r["median_s"], 2)
            fs_line = None
            if fastsim is not None and partner is not None:
                fs_line = side_by_side(r, fastsim.info["cycles"][i], r["partner_times_s"]) | {"version": fastsim.info["version"]}
            for k in ("times_s", "partner_times_s"):
                r.pop(k, None)
            print(json.dumps(r), flush=True)
            if fs_line:
                print(json.dumps(fs_line), flush=True)
    if fastsim is not None:
        fastsim.close()


if __name__ == "__main__":
    main()
