"""PNG figures of the studies and of a run's log (matplotlib, no display needed).

The figure numbers refer to the paper (Wang, Zhu & Zhang 2013) whose figures they reproduce
with hdpt's own data.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hdpt.io import atomic  # noqa: E402
from hdpt.io.tables import read_log  # noqa: E402
from hdpt.units import mps_to_mph, per_h_to_per_s, per_s_to_per_h, radps_to_rpm, rpm_to_radps, w_to_kw  # noqa: E402


def _save(fig, path: Path) -> Path:
    tmp = atomic.temp_path(path)
    try:
        fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
        atomic.commit(tmp, path)
    finally:
        plt.close(fig)
        atomic.discard(tmp)
    return path


def fuel_rate_by_gear(curves, accel_index: int, accels, title: str, path: Path) -> Path:
    """Figure 12: fuel rate against vehicle speed in each gear for one acceleration."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for g in range(curves.fuel_kgph.shape[1]):
        ax.plot(curves.speed_mph, curves.fuel_kgph[accel_index, g], label=f"gear {g + 1}")
    ax.set_xlabel("vehicle speed (mph)")
    ax.set_ylabel("fuel rate (kg/h)")
    ax.set_title(f"{title}: fuel rate per gear at {accels[accel_index]:g} mph/s")
    ax.grid(alpha=0.3)
    ax.legend()
    return _save(fig, path)


def shift_map(schedule, points: list[dict], title: str, path: Path) -> Path:
    """Figures 13–14: crossing points, fitted upshift lines and downshift lines."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, line in enumerate(schedule.speed_throttle.lines):
        c = colors[k % len(colors)]
        ax.plot(line.upshift_speed_mph, line.pedal_pct, "-", color=c, label=f"{line.from_gear}→{line.from_gear + 1} up")
        if line.downshift_speed_mph:
            ax.plot(line.downshift_speed_mph, line.pedal_pct, "--", color=c, label=f"{line.from_gear + 1}→{line.from_gear} down")
        pts = [p for p in points if p["from_gear"] == line.from_gear]
        ax.plot([p["speed_mph"] for p in pts], [p["pedal_pct"] for p in pts], "o", color=c)
    ax.set_xlabel("vehicle speed (mph)")
    ax.set_ylabel("pedal (%)")
    ax.set_ylim(0, 100)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def sweep_figure(sweep: dict, path: Path) -> Path:
    """Figure 17: fuel per cycle relative to the worst α, one panel per cycle."""
    names = list(sweep["cycles"])
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.8), squeeze=False)
    for ax, name in zip(axes[0], names):
        c = sweep["cycles"][name]
        ax.plot(sweep["alpha_deg"], c["fuel_rel"], "o-")
        if c["best_alpha_deg"] is not None:
            ax.axvline(c["best_alpha_deg"], color="grey", ls=":", label=f"best α = {c['best_alpha_deg']:g}°")
        ax.set_title(name)
        ax.set_xlabel("throttle slope α (°)")
        ax.set_ylabel("fuel / fuel at worst α")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"{sweep['vehicle']}: fuel against α, each α with its derived schedule")
    return _save(fig, path)


def compare_figure(cmp: dict, path: Path) -> Path:
    """Fuel saving of each configuration against the baseline, bars per cycle."""
    cycles = list(dict.fromkeys(r["cycle"] for r in cmp["rows"]))
    names = list(dict.fromkeys(r["name"] for r in cmp["rows"]))
    fig, ax = plt.subplots(figsize=(1.8 + 1.6 * len(cycles) * max(1, len(names)) / 2, 4))
    width = 0.8 / max(1, len(names))
    x = np.arange(len(cycles))
    for k, n in enumerate(names):
        vals = [next(r["fuel_saving_pct"] for r in cmp["rows"] if r["cycle"] == c and r["name"] == n) for c in cycles]
        vals = [float("nan") if x is None else x for x in vals]  # no saving without baseline fuel: no bar
        ax.bar(x + (k - (len(names) - 1) / 2) * width, vals, width, label=n)
    ax.axhline(0, color="black", lw=0.8)
    ax.set_xticks(x, cycles)
    ax.set_ylabel(f"fuel saving vs {cmp['baseline']['name']} (%)")
    ax.set_title(f"{cmp['vehicle']}: schedules compared")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


# ----------------------------------------------------------------------------- hdpt plot LOG.mcap


def plot_log(path: Path, out_dir: Path) -> list[Path]:
    """Figures 15, 16 and 2 and a gear/slip timeline from one run's MCAP log."""
    cols, att = read_log(path)
    stem = Path(path).stem
    out_dir.mkdir(parents=True, exist_ok=True)
    d, e, v, f, g = (cols[t] for t in ("/driver", "/engine", "/vehicle", "/fuel", "/gearbox"))
    if not len(v.get("t_s", [])):
        raise ValueError(f"{path}: no /vehicle messages — is this an hdpt log?")
    written = []
    # Figure 15: target and simulated speed
    fig, ax = plt.subplots(figsize=(10, 3.8))
    ax.plot(d["t_s"], mps_to_mph(d["spd_target_mps"]), label="target", lw=1)
    ax.plot(v["t_s"], mps_to_mph(v["spd_vehicle_mps"]), label="simulated", lw=1)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("speed (mph)")
    ax.set_title(f"{stem}: target and simulated speed")
    ax.grid(alpha=0.3)
    ax.legend()
    written.append(_save(fig, out_dir / f"{stem}.speed.png"))
    # Figure 16: fuel rate over time
    fig, ax = plt.subplots(figsize=(10, 3.8))
    ax.plot(f["t_s"], per_s_to_per_h(f["fuel_rate_kgps"]), lw=0.8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("fuel rate (kg/h)")
    ax.set_title(f"{stem}: fuel rate, {f['fuel_kg'][-1]:.3f} kg in total")
    ax.grid(alpha=0.3)
    written.append(_save(fig, out_dir / f"{stem}.fuel_rate.png"))
    # Figure 2: operating points over BSFC contours
    fig, ax = plt.subplots(figsize=(7.5, 5))
    eng = att.get("vehicle.json", {}).get("engine")
    if eng:
        fm = eng["fuel_map"]
        n = np.asarray(fm["speed_rpm"], float)
        t = np.asarray(fm["torque_nm"], float)
        if fm.get("fuel_g_per_s") is not None:
            q = np.asarray(fm["fuel_g_per_s"], float)
        else:
            q = per_h_to_per_s(np.asarray(fm["bsfc_g_per_kwh"], float) * w_to_kw(rpm_to_radps(n[:, None]) * t[None, :]))
            q[:, 0] = fm["zero_torque_fuel_g_per_s"]
        nn, tt = np.meshgrid(n, t, indexing="ij")
        with np.errstate(divide="ignore", invalid="ignore"):
            bsfc = per_s_to_per_h(q) / w_to_kw(rpm_to_radps(nn) * tt)
        fl_n = np.asarray(eng["full_load"]["speed_rpm"])
        fl_t = np.asarray(eng["full_load"]["torque_nm"])
        bsfc = np.where((tt > 0) & (tt <= np.interp(nn, fl_n, fl_t) * 1.02), bsfc, np.nan)
        levels = [190, 195, 200, 205, 210, 220, 230, 250, 280, 320, 400]
        cs = ax.contour(nn, tt, bsfc, levels=levels, colors="grey", linewidths=0.8)
        ax.clabel(cs, fontsize=7, fmt="%d")
        ax.plot(fl_n, fl_t, "k-", lw=1.2, label="full load")
        ax.set_ylim(min(-300.0, float(np.min(e["trq_engine_nm"])) * 1.1), float(np.max(fl_t)) * 1.08)
    rpm = radps_to_rpm(e["spd_engine_radps"])
    ax.plot(rpm, e["trq_engine_nm"], ".", ms=1.5, alpha=0.3, label="operating points")
    ax.set_xlabel("engine speed (rpm)")
    ax.set_ylabel("engine torque (N·m)")
    ax.set_title(f"{stem}: operating points over BSFC (g/kWh)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    written.append(_save(fig, out_dir / f"{stem}.operating_points.png"))
    # gear and clutch slip timeline
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    a1.step(g["t_s"], g["gear"], where="post", label="gear")
    a1.step(g["t_s"], g["gear_target"], where="post", ls=":", label="target gear")
    a1.set_ylabel("gear")
    a1.legend(fontsize=8)
    a1.grid(alpha=0.3)
    a2.plot(g["t_s"], radps_to_rpm(np.abs(g["spd_slip_radps"])), lw=0.8)
    a2.set_ylabel("clutch slip (rpm)")
    a2.set_xlabel("time (s)")
    a2.grid(alpha=0.3)
    a1.set_title(f"{stem}: gear and on-coming clutch slip")
    written.append(_save(fig, out_dir / f"{stem}.gear_slip.png"))
    return written
