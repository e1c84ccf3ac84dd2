"""End-to-end benchmark of `hdpt run vehicles/hd16t.yaml`. Prints one JSON line.

Measures, on this machine:
* the first run's JIT compile cost (a fresh, empty cache folder), then
* the median of N warm runs of the whole command (process start, load, simulate, write log and
  summary) and the peak resident memory of those processes, and
* the median of N warm runs with ``--no-log``, so the cost of writing the 50 Hz MCAP log is
  visible on its own, and
* the median of N ``hdpt plot`` runs on the 50 Hz log written (its four figures).

    python bench/bench_run.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def timed_cli(args, env) -> tuple[float, float]:
    """Wall time and peak resident memory (MB) of one `hdpt` process."""
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "hdpt", *args], cwd=ROOT, env=env, stdout=subprocess.DEVNULL)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f"hdpt {' '.join(args)} failed with exit code {proc.returncode}")
    return wall, usage.ru_maxrss / 1024


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--modes", default="fixed,adaptive")
    a = ap.parse_args()
    med = statistics.median
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "HDPT_CACHE_DIR": str(Path(tmp) / "cache")}
        env.pop("NUMBA_CACHE_DIR", None)
        out = str(Path(tmp) / "runs")
        cold, cold_mb = timed_cli(["run", "vehicles/hd16t.yaml", "--out", out], env)
        for mode in a.modes.split(","):
            cmd = ["run", "vehicles/hd16t.yaml", "--out", out, "--stepping", mode]
            warm_runs = [timed_cli(cmd, env) for _ in range(a.repeat)]
            no_log_runs = [timed_cli([*cmd, "--no-log"], env) for _ in range(a.repeat)]
            stem = "hd16t-ftp75-baseline_engine_speed" + ("" if mode == "fixed" else f"-{mode}")
            mcap_mb = (Path(out) / f"{stem}.mcap").stat().st_size / 1e6
            plot_runs = [timed_cli(["plot", str(Path(out) / f"{stem}.mcap"), "--out", str(Path(tmp) / "plots")], env) for _ in range(a.repeat)]
            print(
                json.dumps(
                    {
                        "bench": "run_end_to_end",
                        "command": f"hdpt run vehicles/hd16t.yaml --stepping {mode}",
                        "repeat": a.repeat,
                        "first_run_with_compile_s": round(cold, 3) if mode == "fixed" else None,
                        "jit_compile_s_estimate": round(cold - med(w for w, _ in warm_runs), 3) if mode == "fixed" else None,
                        "warm_run_median_s": round(med(w for w, _ in warm_runs), 3),
                        "warm_run_min_s": round(min(w for w, _ in warm_runs), 3),
                        "warm_no_log_median_s": round(med(w for w, _ in no_log_runs), 3),
                        "warm_no_log_min_s": round(min(w for w, _ in no_log_runs), 3),
                        "peak_rss_mb_warm": round(max(m for _, m in warm_runs), 1),
                        "peak_rss_mb_first_run": round(cold_mb, 1),
                        "mcap_mb": round(mcap_mb, 2),
                        "plot_median_s": round(med(w for w, _ in plot_runs), 3),  # hdpt plot of that 50 Hz log: four figures
                        "plot_min_s": round(min(w for w, _ in plot_runs), 3),
                    }
                ),
                flush=True,
            )


if __name__ == "__main__":
    main()
