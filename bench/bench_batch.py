"""Benchmark of hdpt batch: 2 vehicles × 3 cycles × 3 α (18 runs, no logs), on the local pool and on a Dask
LocalCluster with 1 and 2 workers. Prints one JSON line: medians of N of the batch's wall time (cluster
start-up measured apart), and the speed-up from 1 to 2 workers.

    python bench/bench_batch.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

JOB = """\
schema_version: 1
name: bench
matrix:
  vehicles: [hd16t, citybus]
  cycles: [ftp75, udds, us06]
  alpha_deg: [30, 40, 65]
"""


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    from hdpt.study import batch as B
    from hdpt.study.engine import DaskEngine, LocalEngine, wait_for_workers

    with tempfile.TemporaryDirectory() as tmp:
        job_path = Path(tmp) / "jobs.yaml"
        job_path.write_text(JOB)
        job = B.load_job(job_path)
        B.run_batch(job, job_path, Path(tmp) / "warm", engine=LocalEngine(1))  # the kernel compiled and cached once
        out: dict[str, float] = {}
        fuel = None
        for label, make, n in (
            ("local_pool_1", lambda: LocalEngine(1), 1),
            ("local_pool_2", lambda: LocalEngine(2), 2),
            ("dask_1_worker", lambda: DaskEngine("local:1"), 1),
            ("dask_2_workers", lambda: DaskEngine("local:2"), 2),
        ):
            t0 = time.perf_counter()
            eng = make()
            wait_for_workers(eng, n)
            B.run_batch(job, job_path, Path(tmp) / "first", engine=eng, resume=False)  # workers load the compiled kernel
            start = time.perf_counter() - t0
            times = []
            for k in range(a.repeat):
                t1 = time.perf_counter()
                res = B.run_batch(job, job_path, Path(tmp) / f"{label}{k}", engine=eng, resume=False)
                times.append(time.perf_counter() - t1)
            eng.close()
            f = [r["fuel_kg"] for r in res.rows]
            assert fuel is None or f == fuel, "results differ between engines"
            fuel = f
            out[f"{label}_median_s"] = round(statistics.median(times), 2)
            out[f"{label}_startup_and_first_s"] = round(start, 2)
    print(
        json.dumps(
            {
                "bench": "batch",
                "runs": 18,
                "cores": len(os.sched_getaffinity(0)),
                "repeat": a.repeat,
                **out,
                "dask_speedup_1_to_2_workers": round(out["dask_1_worker_median_s"] / out["dask_2_workers_median_s"], 2),
                "identical_results": True,
            }
        )
    )


if __name__ == "__main__":
    main()
