"""End-to-end benchmark of `hdpt run vehicles/hd16t.yaml`. Prints one JSON line.

Measures, on this machine, for the ahead-of-time kernel (``python -m hdpt`` here runs this checkout's
hdpt, so build its kernel first: ``python -m hdpt._aot_build hdpt``; the script stops if it is missing)
and for numba's JIT (``HDPT_JIT=1``), alternating:
* the first run on a fresh, empty cache folder (the JIT compiles there; the extension does not), then
* the median of N warm runs of the whole command (process start, load, simulate, write log and
  summary) and the peak resident memory of those processes, and
* the median of N warm runs with ``--no-log``, so the cost of writing the 50 Hz MCAP log is
  visible on its own, and the same with the input cache off (``HDPT_INPUT_CACHE=0``: every run loads,
  validates and compiles its files, as the first run of a changed file does), and
* the median of N ``hdpt plot`` runs on the 50 Hz log written (its four figures).

    python bench/bench_run.py [--repeat 5] [--kernels aot,jit]

One JSON line per stepping mode and kernel.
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


def kernel_status(env) -> str:
    """'ahead-of-time' when the hdpt that ``python -m hdpt`` imports here runs the installed extension, else 'jit: why'."""
    code = "import hdpt._aot as a; print(a.status() or 'ahead-of-time')"
    why = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, check=True).stdout.strip()
    return why if why == "ahead-of-time" else f"jit: {why}"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--modes", default="fixed,adaptive")
    ap.add_argument("--kernels", default="aot,jit", help="aot: the ahead-of-time kernel where installed; jit: HDPT_JIT=1 (numba); both alternate")
    a = ap.parse_args()
    med = statistics.median
    with tempfile.TemporaryDirectory() as tmp:
        base = {**os.environ, "HDPT_CACHE_DIR": str(Path(tmp) / "cache")}
        base.pop("NUMBA_CACHE_DIR", None)
        envs = {k: base | {"HDPT_JIT": "1" if k == "jit" else "0"} for k in a.kernels.split(",")}
        status = {k: kernel_status(e) for k, e in envs.items()}
        if "aot" in status and status["aot"] != "ahead-of-time":
            # `python -m hdpt` here imports this checkout's hdpt, not an installed copy
            raise SystemExit(
                f"bench_run: no ahead-of-time kernel for this checkout ({status['aot']}): build it with "
                "`python -m hdpt._aot_build hdpt` (about a minute), or time numba's JIT alone with --kernels jit"
            )
        out = str(Path(tmp) / "runs")
        # the first run of each kernel on an empty JIT cache: the JIT compiles, the ahead-of-time kernel does not
        first = {k: timed_cli(["run", "vehicles/hd16t.yaml", "--out", out], envs[k]) for k in reversed(list(envs))}
        for mode in a.modes.split(","):
            cmd = ["run", "vehicles/hd16t.yaml", "--out", out, "--stepping", mode]
            stem = "hd16t-ftp75-baseline_engine_speed" + ("" if mode == "fixed" else f"-{mode}")
            log = str(Path(out) / f"{stem}.mcap")
            runs: dict[str, dict[str, list[tuple[float, float]]]] = {k: {"log": [], "no_log": [], "no_log_uncached": [], "plot": []} for k in envs}
            for _ in range(a.repeat):  # the kernels alternate, so a drift of the machine's speed moves both alike
                for k, env in envs.items():
                    runs[k]["log"].append(timed_cli(cmd, env))
                    runs[k]["no_log"].append(timed_cli([*cmd, "--no-log"], env))
                    runs[k]["no_log_uncached"].append(timed_cli([*cmd, "--no-log"], env | {"HDPT_INPUT_CACHE": "0"}))
                    runs[k]["plot"].append(timed_cli(["plot", log, "--out", str(Path(tmp) / "plots")], env))
            mcap_mb = Path(log).stat().st_size / 1e6
            for k, r in runs.items():
                warm = med(w for w, _ in r["log"])
                print(
                    json.dumps(
                        {
                            "bench": "run_end_to_end",
                            "command": f"hdpt run vehicles/hd16t.yaml --stepping {mode}",
                            "kernel": status[k],
                            "repeat": a.repeat,
                            "first_run_s": round(first[k][0], 3) if mode == "fixed" else None,
                            "jit_compile_s_estimate": round(first[k][0] - warm, 3) if mode == "fixed" and k == "jit" else None,
                            "warm_run_median_s": round(warm, 3),
                            "warm_run_min_s": round(min(w for w, _ in r["log"]), 3),
                            "warm_no_log_median_s": round(med(w for w, _ in r["no_log"]), 3),
                            "warm_no_log_min_s": round(min(w for w, _ in r["no_log"]), 3),
                            "warm_no_log_input_cache_off_median_s": round(med(w for w, _ in r["no_log_uncached"]), 3),
                            "peak_rss_mb_warm": round(max(m for _, m in r["log"]), 1),
                            "peak_rss_mb_first_run": round(first[k][1], 1),
                            "mcap_mb": round(mcap_mb, 2),
                            "plot_median_s": round(med(w for w, _ in r["plot"]), 3),  # hdpt plot of that 50 Hz log: four figures
                            "plot_min_s": round(min(w for w, _ in r["plot"]), 3),
                        }
                    ),
                    flush=True,
                )


if __name__ == "__main__":
    main()
