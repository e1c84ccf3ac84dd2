"""Benchmark of the paper's studies, as a user runs them. Prints one JSON line.

* sweep-alpha on hd16t, FTP-75 + US06 + UDDS, α = 5:85:10 — every α's schedule derived (empty
  schedule cache; the JIT cache warm), then the same again with the derived schedules cached;
* compare-schedules: baseline α = 40° engine-speed against α = 40° and 65° derived (warm).
Wall times of the whole commands, median of N, on all cores (--jobs default).

    python bench/bench_studies.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SWEEP = ["sweep-alpha", "vehicles/hd16t.yaml", "--cycles", "ftp75,us06,udds", "--alpha", "5:85:10"]
COMPARE = [
    "compare-schedules",
    "vehicles/hd16t.yaml",
    "--cycles",
    "ftp75,us06,udds",
    "--baseline",
    "alpha=40,schedule=baseline_engine_speed",
    "--candidate",
    "alpha=40,schedule=derived",
    "--candidate",
    "alpha=65,schedule=derived",
]


def wall(args, env, out) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "hdpt", *args, "--out", out], cwd=ROOT, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "HDPT_CACHE_DIR": str(Path(tmp) / "cache")}
        env.pop("NUMBA_CACHE_DIR", None)
        out = str(Path(tmp) / "out")
        wall(["run", "vehicles/hd16t.yaml", "--no-log"], env, out)  # compile the kernel once (JIT cache)
        sweep_cold, sweep_warm, compare = [], [], []
        for _ in range(a.repeat):
            shutil.rmtree(Path(tmp) / "cache" / "schedules", ignore_errors=True)
            sweep_cold.append(wall(SWEEP, env, out))
            sweep_warm.append(wall(SWEEP, env, out))
            shutil.rmtree(Path(tmp) / "cache" / "schedules", ignore_errors=True)
            compare.append(wall(COMPARE, env, out))
    med = statistics.median
    print(
        json.dumps(
            {
                "bench": "studies",
                "cores": len(os.sched_getaffinity(0)),
                "repeat": a.repeat,
                "sweep_alpha_9x3_deriving_median_s": round(med(sweep_cold), 2),
                "sweep_alpha_9x3_cached_schedules_median_s": round(med(sweep_warm), 2),
                "compare_schedules_deriving_median_s": round(med(compare), 2),
            }
        )
    )


if __name__ == "__main__":
    main()
