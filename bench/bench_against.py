"""End-to-end timings of this checkout against another commit, alternating. Prints one JSON line.

This machine's speed drifts by up to 2× within an hour, so a before/after figure is only worth
something when both sides run in the same minutes. This script checks REV out into a temporary git
worktree, warms both sides' compiled-code caches, then runs ROUNDS rounds of, on each side in turn:
`hdpt run vehicles/hd16t.yaml --no-log`, the same with its 50 Hz log, and `hdpt plot` of that log.
It prints each command's median and fastest wall time per side.

    python bench/bench_against.py b0fc885 [--rounds 7] [--aot]

With ``--aot`` the other side's ahead-of-time kernel is built into its worktree first (about a
minute), so that both sides run as an installed hdpt does; this side's is the checkout's own (build
it with ``python -m hdpt._aot_build hdpt``). Without it, a side with no built kernel runs numba's JIT.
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
STEM = "hd16t-ftp75-baseline_engine_speed"


def timed(tree: Path, env: dict, args: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "hdpt", *args], cwd=tree, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rev", help="the commit to compare against (any git revision)")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--aot", action="store_true", help="build the other side's ahead-of-time kernel first")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        other = Path(tmp) / "other"
        subprocess.run(["git", "worktree", "add", "--detach", str(other), a.rev], cwd=ROOT, check=True, capture_output=True)
        try:
            sides = {}
            for name, tree in (("this", ROOT), ("other", other)):
                env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
                env |= {"PYTHONPATH": str(tree), "HDPT_CACHE_DIR": str(Path(tmp) / f"cache-{name}")}
                if a.aot and name == "other":
                    subprocess.run([sys.executable, "-m", "hdpt._aot_build", "hdpt"], cwd=tree, env=env, check=True, capture_output=True)
                out = Path(tmp) / f"runs-{name}"
                timed(tree, env, ["run", "vehicles/hd16t.yaml", "--out", str(out)])  # compiles into its cache
                timed(tree, env, ["plot", str(out / f"{STEM}.mcap"), "--out", str(Path(tmp) / f"plots-{name}")])
                sides[name] = (tree, env, out)
            times: dict[str, dict[str, list[float]]] = {n: {"no_log": [], "log": [], "plot": []} for n in sides}
            for _ in range(a.rounds):
                for name, (tree, env, out) in sides.items():
                    times[name]["no_log"].append(timed(tree, env, ["run", "vehicles/hd16t.yaml", "--no-log", "--out", str(out)]))
                    times[name]["log"].append(timed(tree, env, ["run", "vehicles/hd16t.yaml", "--out", str(out)]))
                    plots = str(Path(tmp) / f"plots-{name}")
                    times[name]["plot"].append(timed(tree, env, ["plot", str(out / f"{STEM}.mcap"), "--out", plots]))
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(other)], cwd=ROOT, capture_output=True)
    result: dict = {"bench": "against", "rev": a.rev, "rounds": a.rounds, "aot": a.aot}
    for name, per in times.items():
        for cmd, ts in per.items():
            result[f"{name}_{cmd}_median_s"] = round(statistics.median(ts), 3)
            result[f"{name}_{cmd}_min_s"] = round(min(ts), 3)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
