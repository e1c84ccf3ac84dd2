"""PNG figures of the studies and of a run's log (matplotlib, no display needed).

The figure numbers refer to the paper (Wang, Zhu & Zhang 2013) whose figures they reproduce
with hdpt's own data.
"""

from __future__ import annotations

import textwrap
from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from hdpt.io import atomic  # noqa: E402
from hdpt.io.tables import read_log  # noqa: E402
from hdpt.units import mps_to_kmh, mps_to_mph, per_h_to_per_s, per_s_to_per_h, radps_to_rpm, rpm_to_radps, w_to_kw  # noqa: E402


def _save(fig, path: Path, tight: bool = True) -> Path:
    """The figure as a PNG, atomically. ``tight=False`` for figures laid out already (``_margins`` or
    "constrained"): one drawing pass instead of two. zlib level 1: PNGs a little larger, written faster."""
    tmp = atomic.temp_path(path)
    try:
        fig.savefig(tmp, dpi=110, bbox_inches="tight" if tight else None, format="png", pil_kwargs={"compress_level": 1})
        atomic.commit(tmp, path)
    finally:
        plt.close(fig)
        atomic.discard(tmp)
    return path


def _margins(fig, title: str, *, rows: int = 1, left_in: float = 0.85, right_in: float = 0.25, bottom_in: float = 0.55, gap_in: float = 0.2) -> None:
    """Fixed margins in inches: room for 10 pt tick labels, an axis label and the lines of a 12 pt
    ``title``. The log figures' layout without the "constrained" engine, which measures every text
    before drawing (1.8 s of the 4 s ``hdpt plot`` spent drawing a 50 Hz log's four figures here)."""
    w, h = fig.get_size_inches()
    lines = title.count("\n") + 1
    top_in = 0.25 + 0.2 * lines
    axes_in = (h - top_in - bottom_in - (rows - 1) * gap_in) / rows
    fig.subplots_adjust(left=left_in / w, right=1 - right_in / w, bottom=bottom_in / h, top=1 - top_in / h, hspace=gap_in / axes_in)


def fuel_rate_by_gear(curves, accel_index: int, accels, title: str, path: Path, alpha_deg: float | None = None) -> Path:
    """Figure 12: fuel rate against vehicle speed in each gear for one acceleration."""
    if alpha_deg is not None:
        title = f"{title}, α = {alpha_deg:g}°"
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
        ax.plot([p["speed_mph"] for p in pts], [p["pedal_pct"] for p in pts], "o", color=c, label=f"{line.from_gear}→{line.from_gear + 1} crossing points")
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
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.8), squeeze=False, layout="constrained")
    for k, (ax, name) in enumerate(zip(axes[0], names)):
        c = sweep["cycles"][name]
        ax.plot(sweep["alpha_deg"], c["fuel_rel"], "o-")
        if c["best_alpha_deg"] is not None:
            ax.axvline(c["best_alpha_deg"], color="grey", ls=":", label=f"best α = {c['best_alpha_deg']:g}°")
        ax.set_title(name)
        ax.set_xlabel("throttle slope α (°)")
        if k == 0:  # one label for the row: the panels' labels would run into their neighbours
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


def convergence_figure(history: dict, title: str, path: Path, start: float | None = None, baseline: float | None = None) -> Path:
    """hdpt optimize: the best objective found against the evaluations made."""
    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.plot(history["evaluations"], history["best_objective"], lw=1.5, label="best so far")
    best = min(history["best_objective"]) if history["best_objective"] else None
    top = None
    if best is not None and baseline is not None and baseline > best:
        span = baseline - best  # the interesting part: between the best found and the baseline
        top = baseline + 0.35 * span
        ax.set_ylim(best - 0.15 * span, top)
    for value, label, style in ((start, "starting schedule", "--"), (baseline, "baseline", ":")):
        if value is not None:
            off = " (above the axis)" if top is not None and value > top else ""
            ax.axhline(value, color="gray", ls=style, lw=1, label=f"{label} ({value:.4f}){off}")
    ax.set_xlabel("evaluations")
    ax.set_ylabel("objective (weighted fuel / baseline's + penalties)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


# ----------------------------------------------------------------------------- hdpt plot LOG.mcap


def _to_mph(v) -> np.ndarray:
    return mps_to_mph(np.asarray(v, float))


def _to_kmh(v) -> np.ndarray:
    return mps_to_kmh(np.asarray(v, float))


SPEED_UNITS: dict[str, tuple[str, Callable[[Any], np.ndarray]]] = {"mph": ("mph", _to_mph), "kmh": ("km/h", _to_kmh)}


def speed_unit_of(cycle_doc: dict | None) -> str:
    """The unit the cycle file gave its speeds in (mph or km/h; m/s is shown as km/h, the unit engineers read)."""
    if cycle_doc and cycle_doc.get("speed_mph") is not None:
        return "mph"
    return "kmh"


def _envelope(t: np.ndarray, y: np.ndarray, bins: int = 2000) -> tuple[np.ndarray, np.ndarray]:
    """At most 2 × ``bins`` points that draw like all of them: each bin's minimum and maximum, in time order
    (a 50 Hz FTP-75 log has 94,000 rows; a 10-inch figure has about 1,100 pixel columns)."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    if len(t) <= 2 * bins:
        return t, y
    edges = np.linspace(0, len(t), bins + 1).astype(int)
    lo = np.minimum.reduceat(y, edges[:-1])
    hi = np.maximum.reduceat(y, edges[:-1])
    tb = t[edges[:-1]]
    te = t[np.minimum(edges[1:], len(t)) - 1]
    return np.column_stack([tb, te]).ravel(), np.column_stack([lo, hi]).ravel()


def plot_log(path: Path, out_dir: Path, units: str | None = None) -> list[Path]:
    """Figures 15, 16 and 2 and a gear/slip timeline from one run's MCAP log. ``units``: mph or kmh for the
    speed axes (default: the cycle file's unit)."""
    cols, att = read_log(path)
    stem = Path(path).stem
    out_dir.mkdir(parents=True, exist_ok=True)
    d, e, v, f, g = (cols[t] for t in ("/driver", "/engine", "/vehicle", "/fuel", "/gearbox"))
    if not len(v.get("t_s", [])):
        raise ValueError(f"{path}: no /vehicle messages — is this an hdpt log?")
    unit, conv = SPEED_UNITS[units or speed_unit_of(att.get("cycle.json"))]
    alpha = att.get("vehicle.json", {}).get("engine_controller", {}).get("alpha_deg")
    tag = f"{stem}" + (f", α = {alpha:g}°" if isinstance(alpha, int | float) else "")
    # "<run>: <subject>"; a long run name goes on lines of its own above the subject
    head = "\n".join(textwrap.wrap(tag, 90)) + "\n" if len(tag) > 60 else f"{tag}: "
    written = []
    # Figure 15: target and simulated speed
    fig, ax = plt.subplots(figsize=(10, 3.8))
    ax.plot(*_envelope(d["t_s"], conv(d["spd_target_mps"])), label="target", lw=1)
    ax.plot(*_envelope(v["t_s"], conv(v["spd_vehicle_mps"])), label="simulated", lw=1)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"speed ({unit})")
    _margins(fig, ax.set_title(f"{head}target and simulated speed").get_text())
    ax.grid(alpha=0.3)
    ax.legend()
    written.append(_save(fig, out_dir / f"{stem}.speed.png", tight=False))
    # Figure 16: fuel rate over time
    fig, ax = plt.subplots(figsize=(10, 3.8))
    ax.plot(*_envelope(f["t_s"], per_s_to_per_h(f["fuel_rate_kgps"])), lw=0.8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("fuel rate (kg/h)")
    _margins(fig, ax.set_title(f"{head}fuel rate, {f['fuel_kg'][-1]:.3f} kg in total").get_text())
    ax.grid(alpha=0.3)
    written.append(_save(fig, out_dir / f"{stem}.fuel_rate.png", tight=False))
    # Figure 2: operating points over BSFC, filled contours with a colour bar
    fig, ax = plt.subplots(figsize=(8, 5))
    title = f"{head}operating points over BSFC"
    _margins(fig, title, right_in=0.2)  # before the colour bar, which takes its room from the axes
    eng = att.get("vehicle.json", {}).get("engine")
    rpm = radps_to_rpm(e["spd_engine_radps"])
    trq = np.asarray(e["trq_engine_nm"], float)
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
        best = float(np.nanmin(bsfc)) if np.isfinite(bsfc).any() else 185.0
        low = 5.0 * np.floor(best / 5.0)  # the first level at or below the map's best point: no hole at the sweet spot
        levels = [low + d for d in (0, 5, 10, 15, 20, 25, 35, 45, 65, 95, 135, 215)]
        cf = ax.contourf(nn, tt, bsfc, levels=levels, cmap="viridis_r", extend="max", alpha=0.85)
        fig.colorbar(cf, ax=ax, label="BSFC (g/kWh)")
        ax.plot(fl_n, fl_t, "k-", lw=1.2, label="full load")
        ax.set_ylim(min(-300.0, float(np.min(trq)) * 1.1), float(np.max(fl_t)) * 1.08)
    # one dot per occupied 5 rpm × 5 N·m cell: the same picture as every row, at a fraction of the drawing
    ix, iy = np.round(rpm / 5.0).astype(np.int64), np.round(trq / 5.0).astype(np.int64)
    lo_y = int(iy.min()) if len(iy) else 0
    key = np.unique(ix * (1 << 32) + (iy - lo_y))  # one integer per cell: a 1-D unique, far faster than rows
    cells = np.column_stack([key >> 32, (key & 0xFFFFFFFF) + lo_y]) * 5.0
    ax.plot(cells[:, 0], cells[:, 1], ".", ms=1.5, color="crimson", alpha=0.5, label="operating points")
    ax.set_xlabel("engine speed (rpm)")
    ax.set_ylabel("engine torque (N·m)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    written.append(_save(fig, out_dir / f"{stem}.operating_points.png", tight=False))
    # gear and clutch slip timeline
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    gt, gg = np.asarray(g["t_s"]), np.asarray(g["gear"])
    change = np.flatnonzero(np.diff(gg) != 0) + 1  # a step plot needs only the rows where the gear changes
    keep = np.unique(np.concatenate([[0], change, [len(gg) - 1]]))
    a1.step(gt[keep], gg[keep], where="post", label="gear")
    tg = np.asarray(g["gear_target"])
    ct = np.unique(np.concatenate([[0], np.flatnonzero(np.diff(tg) != 0) + 1, [len(tg) - 1]]))
    a1.step(gt[ct], tg[ct], where="post", ls=":", label="target gear")
    a1.set_ylabel("gear")
    a1.yaxis.set_major_locator(MaxNLocator(integer=True))
    a1.legend(fontsize=8)
    a1.grid(alpha=0.3)
    a2.plot(*_envelope(gt, radps_to_rpm(np.abs(g["spd_slip_radps"]))), lw=0.8)
    a2.set_ylabel("clutch slip (rpm)")
    a2.set_xlabel("time (s)")
    a2.grid(alpha=0.3)
    _margins(fig, a1.set_title(f"{head}gear and on-coming clutch slip").get_text(), rows=2)
    written.append(_save(fig, out_dir / f"{stem}.gear_slip.png", tight=False))
    return written


def _legend_label(text: str) -> str:
    """A run's legend entry, wrapped: the legends beside the overlay's panels stay narrow for long run names."""
    return "\n".join(textwrap.wrap(text, 36))


def plot_overlay(paths: list[Path], out_dir: Path, units: str | None = None) -> Path:
    """Several runs' logs on one figure, on simulated time: speed (with the first run's target), engine speed,
    gear and fuel used. Written as ``<first stem>.vs.<second stem>….overlay.png``."""
    runs = []
    for p in paths:
        cols, att = read_log(p)
        if not len(cols["/vehicle"].get("t_s", [])):
            raise ValueError(f"{p}: no /vehicle messages — is this an hdpt log?")
        runs.append((Path(p).stem, cols, att))
    unit, conv = SPEED_UNITS[units or speed_unit_of(runs[0][2].get("cycle.json"))]
    fig, axes = plt.subplots(4, 1, figsize=(11, 9), sharex=True, layout="constrained")
    d0 = runs[0][1]["/driver"]
    axes[0].plot(*_envelope(d0["t_s"], conv(d0["spd_target_mps"])), color="black", lw=0.8, ls=":", label=_legend_label(f"target ({runs[0][0]})"))
    for stem, cols, _ in runs:
        v, e, g, f = cols["/vehicle"], cols["/engine"], cols["/gearbox"], cols["/fuel"]
        label = _legend_label(stem)
        axes[0].plot(*_envelope(v["t_s"], conv(v["spd_vehicle_mps"])), lw=0.9, label=label)
        axes[1].plot(*_envelope(e["t_s"], radps_to_rpm(e["spd_engine_radps"])), lw=0.7, label=label)
        axes[2].step(g["t_s"], g["gear"], where="post", lw=0.9, label=label)
        axes[3].plot(*_envelope(f["t_s"], f["fuel_kg"]), lw=1.0, label=_legend_label(f"{stem}: {f['fuel_kg'][-1]:.3f} kg"))
    for ax, lab in zip(axes, (f"speed ({unit})", "engine speed (rpm)", "gear", "fuel used (kg)")):
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[2].yaxis.set_major_locator(MaxNLocator(integer=True))
    # the legends beside the panels, not over the data: one for the runs, one for the fuel totals
    axes[0].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    axes[3].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    axes[-1].set_xlabel("simulated time (s)")
    fig.suptitle("\n".join(textwrap.wrap(" vs ".join(r[0] for r in runs), 130)), fontsize=9)  # over the whole figure, legends included
    name = ".vs.".join(r[0] for r in runs)[:200]
    return _save(fig, out_dir / f"{name}.overlay.png", tight=False)
