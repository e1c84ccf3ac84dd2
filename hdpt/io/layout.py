"""The Foxglove layout hdpt ships (``hdpt layout > hdpt.json``; in Foxglove: Layouts → Import from file).

Built with foxglove-sdk's layout types, so the file follows the schema Foxglove reads. Panels: the
speed trace (target and actual, km/h), engine speed against vehicle speed (the XY operating-point
plot: each gear a line), gear, target gear and lock-up, on-coming clutch slip, the clutch pressures,
fuel rate, fuel used, and the ``/events`` log (shifts with their quality, lock-up, faults); one
quantity per panel, so no scale flattens another.
"""

from __future__ import annotations

from collections.abc import Sequence


def layout_json(clutches: Sequence[str] = ("CL", "CH", "CR", "C1", "C2")) -> str:
    import foxglove.layouts as fl

    def plot(title: str, series: list[tuple[str, str]], y_label: str, **cfg) -> fl.SplitItem:
        return fl.SplitItem(
            content=fl.PlotPanel(
                title=title,
                config=fl.PlotConfig(
                    paths=[fl.PlotSeries(value=v, label=label, enabled=True, timestamp_method="receiveTime") for v, label in series],
                    y_axis_label=y_label,
                    show_legend=True,
                    legend_display="top",
                    is_synced=True,
                    **cfg,
                ),
            )
        )

    speed = plot("speed trace", [("/driver.spd_target_mps", "target m/s"), ("/vehicle.spd_vehicle_mps", "vehicle m/s")], "m/s")
    speed_kph = plot("vehicle speed, km/h", [("/vehicle.spd_vehicle_kph", "vehicle km/h")], "km/h")
    xy = fl.SplitItem(
        content=fl.PlotPanel(
            title="engine speed against vehicle speed",
            config=fl.PlotConfig(
                paths=[fl.PlotSeries(value="/engine.spd_engine_rpm", label="engine rpm", enabled=True, timestamp_method="receiveTime", show_line=False)],
                x_axis_val="custom",
                x_axis_path=fl.PlotXAxisPath(value="/engine.spd_vehicle_kph", enabled=True),
                x_axis_label="vehicle speed (km/h)",
                y_axis_label="engine speed (rpm)",
                time_range="all",
                show_legend=False,
            ),
        )
    )
    # one quantity (one scale) per panel: a gear number beside a slip in rad/s, or kg/s beside kg, would flatten one of them
    gear = plot("gear", [("/gearbox.gear", "gear"), ("/gearbox.gear_target", "target gear"), ("/converter.lockup", "lock-up (0/1)")], "gear")
    slip = plot("on-coming clutch slip", [("/gearbox.spd_slip_radps", "slip rad/s")], "rad/s")
    pressures = plot("clutch pressures", [(f"/gearbox.clutches.{c}.pressure_pa", f"{c} Pa") for c in clutches], "Pa")
    fuel = plot("fuel rate", [("/fuel.fuel_rate_kgps", "rate kg/s")], "kg/s")
    fuel_used = plot("fuel used", [("/fuel.fuel_kg", "used kg")], "kg")
    engine = plot(
        "engine torque",
        [("/engine.trq_engine_nm", "actual N·m"), ("/engine.trq_command_nm", "command N·m"), ("/engine.trq_full_load_nm", "full load N·m")],
        "N·m",
    )
    events = fl.SplitItem(content=fl.LogPanel(title="events", config=fl.LogConfig(topic_to_render="/events", show_level=True, show_name=True)))
    left = fl.SplitItem(proportion=3, content=fl.SplitContainer(direction="column", items=[speed, speed_kph, gear, slip, pressures]))
    right = fl.SplitItem(proportion=2, content=fl.SplitContainer(direction="column", items=[xy, engine, fuel, fuel_used, events]))
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[left, right])).to_json()
