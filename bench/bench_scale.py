"""Scale benchmark: `hdpt run` (with the 50 Hz MCAP log) on 0.1×, 1× and 10× FTP-75-length cycles.

The long cycles are FTP-75 repeated; the short one is its first 187 s. Prints one JSON line with
wall time and peak memory of each run, so linear time and flat memory are visible.

    python bench/bench_scale.py [--with-long-haul]
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def ftp75():
    with (ROOT / "cycles" / "ftp75.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    return [float(r["time_s"]) for r in rows], [float(r["speed_mps"]) for r in rows]


def write_cycle(folder: Path, name: str, t, v) -> Path:
    (folder / f"{name}.csv").write_text("time_s,speed_mps\n" + "".join(f"{a},{b}\n" for a, b in zip(t, v)))
    p = folder / f"{name}.yaml"
    p.write_text(f"schema_version: 1\nname: {name}\nsource: FTP-75 (cycles/ftp75.csv) scaled for the benchmark\ncsv: {name}.csv\n")
    return p


def measure(cycle: Path, out: Path) -> dict:
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-m", "hdpt", "run", "vehicles/hd16t.yaml", "--cycle", str(cycle), "--out", str(out)], cwd=ROOT, stdout=subprocess.DEVNULL
    )
    _, status, usage = os.wait4(proc.pid, 0)
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"run on {cycle} failed")
    return {"wall_s": round(time.perf_counter() - t0, 2), "peak_rss_mb": round(usage.ru_maxrss / 1024, 1)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--with-long-haul", action="store_true", help="also run cycles/long_haul_truck.yaml (83,042 s)")
    a = ap.parse_args()
    t, v = ftp75()
    dur = t[-1]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cases = {}
        short = [(ti, vi) for ti, vi in zip(t, v) if ti <= 0.1 * dur]
        cases["0.1x"] = write_cycle(tmp, "ftp75_x0_1", *zip(*short))
        cases["1x"] = ROOT / "cycles" / "ftp75.yaml"
        tt, vv = [], []
        for k in range(10):
            start = k * (dur + 1.0)
            tt += [start + ti for ti in t]
            vv += v
        cases["10x"] = write_cycle(tmp, "ftp75_x10", tt, vv)
        if a.with_long_haul:
            cases["long_haul_83042s"] = ROOT / "cycles" / "long_haul_truck.yaml"
        measure(cases["1x"], tmp / "runs")  # warm the JIT cache
        res = {name: measure(c, tmp / "runs") for name, c in cases.items()}
    sim = {"0.1x": 0.1 * dur, "1x": dur, "10x": 10 * dur + 9, "long_haul_83042s": 83042.0}
    for name, r in res.items():
        r["simulated_s"] = round(sim[name], 1)
        r["wall_per_1000_sim_s"] = round(r["wall_s"] / sim[name] * 1000, 3)
    print(json.dumps({"bench": "scale", "command": "hdpt run vehicles/hd16t.yaml --cycle <cycle>", "log_rate_hz": 50, "runs": res}))


if __name__ == "__main__":
    main()
