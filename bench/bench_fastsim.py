"""Throughput of FASTSim 3.1 (NREL's quasi-static vehicle simulator, Rust core) on UDDS and FTP-75, for comparison with hdpt.

What it measures: for each cycle, a fresh ``fastsim.SimDrive(vehicle, cycle)`` is built and run to the end of the cycle
(``SimDrive.run()``; ``walk()`` is its deprecated alias in 3.1 and takes the same path). One warm-up run is discarded, then
``--repeats`` runs are timed. ``walk_s_*`` times the run alone; ``build_walk_s_median`` also includes building the SimDrive
(which copies the vehicle and the cycle). Throughput ``sim_s_per_wall_s`` = simulated seconds / median run time.
FASTSim takes one step per cycle row, so the step is the cycle's own resolution (1 s for UDDS and FTP-75).

Cycles: a name FASTSim ships (``udds``, ``hwfet``) is loaded with ``Cycle.from_resource``; a path is read as an hdpt cycle
YAML (inline columns or a ``csv:`` file next to it) and handed to ``Cycle.from_dict``. The default FTP-75 is hdpt's own
``cycles/ftp75.yaml`` (FASTSim 3.1 ships no FTP-75). The default vehicle is the heaviest conventional vehicle shipped in
FASTSim 3.1's resources (no heavy-duty vehicle is shipped); ``--vehicle`` takes another resource name or a file.

How to run (FASTSim is installed in a separate venv, for this bench only; it is never a dependency of hdpt, and this
script does not import hdpt):

    python3 -m venv /path/to/venv-with-fastsim
    /path/to/venv-with-fastsim/bin/pip install -r bench/requirements-fastsim.txt
    /path/to/venv-with-fastsim/bin/python bench/bench_fastsim.py [--repeats 20] [--save-interval 1|none]

With ``--serve`` it runs one cycle per index read from stdin and prints each run's time, so that
``bench/bench_kernel.py --fastsim-python`` can alternate FASTSim's runs with hdpt's in one process pair (both see
the same machine load; this machine's load moves a median by tens of per cent between minutes).

Prints one JSON line per cycle. Exits 2 (JSON error line on stdout, message on stderr) if fastsim is not importable.
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_VEHICLE = "2026_Chrysler_Pacifica_Select.yaml"
DEFAULT_CYCLES = ["udds", str(ROOT / "cycles" / "ftp75.yaml")]
MPS = {"speed_mps": 1.0, "speed_kmh": 1 / 3.6, "speed_mph": 0.44704}
INSTALL_HINT = "fastsim not installed: pip install -r bench/requirements-fastsim.txt"

try:
    import fastsim
except ImportError:
    fastsim = None


def read_hdpt_cycle(path: Path) -> tuple[str, dict[str, list[float]]]:
    """An hdpt cycle YAML as (name, FASTSim cycle dict with time_seconds, speed_meters_per_second and maybe grade)."""
    import yaml  # PyYAML comes with fastsim

    spec = yaml.safe_load(path.read_text())
    cols: dict[str, list[float]] = {}
    if spec.get("csv"):
        with (path.parent / spec["csv"]).open(newline="") as f:
            for row in csv.DictReader(f):
                for k, v in row.items():
                    cols.setdefault(k.strip(), []).append(float(v))
    cols.update({k: [float(x) for x in v] for k, v in spec.items() if isinstance(v, list)})
    speed_keys = [k for k in MPS if k in cols]
    if len(speed_keys) != 1 or "time_s" not in cols:
        raise ValueError(f"{path}: need time_s and exactly one of {list(MPS)}")
    out = {"time_seconds": cols["time_s"], "speed_meters_per_second": [v * MPS[speed_keys[0]] for v in cols[speed_keys[0]]]}
    if "grade_frac" in cols:
        out["grade"] = cols["grade_frac"]
    elif "grade_pct" in cols:
        out["grade"] = [g / 100 for g in cols["grade_pct"]]
    return str(spec.get("name") or path.stem), out


def load_cycle(arg: str) -> tuple[str, str, Any]:
    """(name, source, fastsim.Cycle) from a FASTSim resource name or an hdpt cycle YAML path."""
    resources = {Path(str(r)).stem.lower(): str(r) for r in fastsim.Cycle.list_resources()}
    if arg.lower() in resources:
        return arg.lower(), f"fastsim resource {resources[arg.lower()]}", fastsim.Cycle.from_resource(resources[arg.lower()])
    path = Path(arg)
    name, data = read_hdpt_cycle(path)
    try:
        src = str(path.resolve().relative_to(ROOT))
    except ValueError:
        src = str(path)
    return name, f"hdpt {src}", fastsim.Cycle.from_dict(data)


def load_vehicle(arg: str, save_interval: int | None) -> Any:
    veh = fastsim.Vehicle.from_file(arg) if Path(arg).is_file() else fastsim.Vehicle.from_resource(arg)
    veh.set_save_interval(save_interval)
    return veh


def run_once(veh: Any, cyc: Any) -> tuple[float, float, Any]:
    """(run_s, build_plus_run_s, finished SimDrive)."""
    t0 = time.perf_counter()
    sd = fastsim.SimDrive(veh, cyc)
    t1 = time.perf_counter()
    sd.run()  # walk() in 3.1 is a deprecated alias of run()
    t2 = time.perf_counter()
    return t2 - t1, t2 - t0, sd


def fuel_mj(sd: Any) -> float | None:
    """Fuel energy of the last run, MJ (sanity figure; None if the powertrain has no fuel converter)."""
    pt = sd.to_dict()["veh"]["pt_type"]
    for body in pt.values():
        fc = body.get("fc") if isinstance(body, dict) else None
        if fc:
            return round(fc["state"]["energy_fuel_joules"] / 1e6, 4)
    return None


def bench(cycle_arg: str, veh: Any, vehicle_name: str, repeats: int, save_interval: int | None) -> dict[str, Any]:
    name, source, cyc = load_cycle(cycle_arg)
    t = cyc.to_dict()["time_seconds"]
    steps = {round(b - a, 9) for a, b in zip(t, t[1:])}
    sim_s = t[-1] - t[0]
    warmup_s, _, _ = run_once(veh, cyc)
    runs = [run_once(veh, cyc) for _ in range(repeats)]
    walk = [r[0] for r in runs]
    med = statistics.median(walk)
    return {
        "bench": "fastsim",
        "version": fastsim.__version__,
        "cycle": name,
        "cycle_source": source,
        "vehicle": vehicle_name,
        "veh_type": veh.veh_type(),
        "mass_kg": round(float(veh.to_dict()["mass_kilograms"]), 1),
        "dt_s": steps.pop() if len(steps) == 1 else None,
        "points": cyc.len(),
        "sim_s": sim_s,
        "save_interval": save_interval,
        "walk_s_median": round(med, 6),
        "walk_s_min": round(min(walk), 6),
        "build_walk_s_median": round(statistics.median(r[1] for r in runs), 6),
        "warmup_s": round(warmup_s, 6),
        "sim_s_per_wall_s": round(sim_s / med),
        "us_per_step": round(med / (cyc.len() - 1) * 1e6, 2),
        "fuel_mj": fuel_mj(runs[-1][2]),
        "repeats": repeats,
    }


def serve(cycle_args: list[str], veh: Any, vehicle_name: str) -> None:
    """Interleaved mode for ``bench/bench_kernel.py``: load the cycles, print one JSON line describing
    them, then for each line ``I`` read from stdin run cycle I once (a fresh SimDrive) and print its
    run time in seconds; stop at end of input. The caller alternates these runs with its own, so both
    see the same machine load."""
    cycles = [load_cycle(arg) for arg in cycle_args]
    info = []
    for name, source, cyc in cycles:
        t = cyc.to_dict()["time_seconds"]
        run_once(veh, cyc)  # warm-up
        info.append({"cycle": name, "cycle_source": source, "points": cyc.len(), "sim_s": t[-1] - t[0]})
    print(json.dumps({"bench": "fastsim", "version": fastsim.__version__, "vehicle": vehicle_name, "cycles": info}), flush=True)
    for line in sys.stdin:
        walk_s, _, _ = run_once(veh, cycles[int(line)][2])
        print(repr(walk_s), flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--repeats", type=int, default=20, help="timed runs per cycle after one warm-up (default 20)")
    ap.add_argument("--vehicle", default=DEFAULT_VEHICLE, help=f"FASTSim vehicle resource name or file (default {DEFAULT_VEHICLE})")
    ap.add_argument("--cycles", nargs="+", default=DEFAULT_CYCLES, help="FASTSim cycle resource names (udds, hwfet) or hdpt cycle YAMLs")
    ap.add_argument("--save-interval", default="1", help="FASTSim history save interval in steps; 'none' records no history (default 1, FASTSim's)")
    ap.add_argument("--serve", action="store_true", help="interleaved mode for bench_kernel.py: run a cycle once per index read from stdin")
    a = ap.parse_args()
    if fastsim is None:
        print(json.dumps({"bench": "fastsim", "error": INSTALL_HINT}))
        print(INSTALL_HINT, file=sys.stderr)
        return 2
    if a.repeats < 1:
        ap.error("--repeats must be >= 1")
    save_interval = None if a.save_interval.lower() == "none" else int(a.save_interval)
    veh = load_vehicle(a.vehicle, save_interval)
    vehicle_name = str(veh.to_dict().get("name") or Path(a.vehicle).stem)
    if a.serve:
        serve(a.cycles, veh, vehicle_name)
        return 0
    for cycle_arg in a.cycles:
        print(json.dumps(bench(cycle_arg, veh, vehicle_name, a.repeats, save_interval)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
