"""Benchmark of hdpt optimize: α + 12 shift-line parameters over FTP-75, US06 and UDDS with a budget of
600 evaluations, on the local pool (2 processes) and on a two-worker Dask LocalCluster with the same seed.
Prints one JSON line: each engine's wall time for the whole study (baseline runs, derived start, search,
the best schedule's runs), the search's evaluations, the best objective, and whether the two results agree.

    python bench/bench_optimize.py [--budget 600] [--seed 1] [--start alpha=65,schedule=derived]

The issue's target: ≤ 10 minutes here for the 600-evaluation search, the same result on Dask.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--budget", type=int, default=600)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--start", default="alpha=65,schedule=derived")
    ap.add_argument("--cycles", default="ftp75,us06,udds")
    a = ap.parse_args()
    from hdpt.study import optimize as opt
    from hdpt.study import runner
    from hdpt.study.engine import DaskEngine, LocalEngine, wait_for_workers

    vpath = ROOT / "vehicles" / "hd16t.yaml"
    veh = runner.load_vehicle(vpath)
    cycles = runner.resolve_cycles(a.cycles, vpath)
    base = runner.parse_config("alpha=40,schedule=baseline_engine_speed", veh, vpath)
    start = runner.parse_config(a.start, veh, vpath)
    settings = opt.OptimizeSettings(budget=a.budget, seed=a.seed)
    out: dict = {"budget": a.budget, "seed": a.seed, "cycles": a.cycles, "dimensions": 1 + 4 * (len(veh.gearbox.gears) - 1)}
    results = {}
    for label, make in (("local_pool_2", lambda: LocalEngine(2)), ("dask_2_workers", lambda: DaskEngine("local:2"))):
        eng = make()
        try:
            wait_for_workers(eng, 2)
            t0 = time.perf_counter()
            res, best, _ = opt.run_optimization(vpath, cycles, opt.parse_weights(None, len(cycles)), base, start, settings, eng)
            wall = time.perf_counter() - t0
        finally:
            eng.close()
        results[label] = res
        out[label] = {
            "wall_s": round(wall, 1),
            "search_s": round(res["wall_s"], 1),
            "evaluations": res["provenance"]["evaluations"],
            "objective": res["objective"]["best"],
        }
    a_res, b_res = results["local_pool_2"], results["dask_2_workers"]
    out["same_result"] = a_res["provenance"]["x"] == b_res["provenance"]["x"] and a_res["objective"]["best"] == b_res["objective"]["best"]
    out["alpha_deg"] = a_res["provenance"]["alpha_deg"]
    out["fuel_kg"] = {c: {k: v["fuel_kg"] if v else None for k, v in figs.items()} for c, figs in a_res["cycles"].items()}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
