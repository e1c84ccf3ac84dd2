"""Command line: a few lines per command, calling hdpt.api."""

from __future__ import annotations

import json
import sys
import time

import click

from hdpt import __version__
from hdpt.errors import HdptError


class Progress:
    """A one-line progress bar on stderr, shown only once a run has taken more than a moment."""

    def __init__(self, label: str, delay_s: float = 0.5):
        self.label = label
        self.t0 = time.monotonic()
        self.delay_s = delay_s
        self.shown = False
        self.enabled = sys.stderr.isatty()

    def __call__(self, done: float, total: float) -> None:
        if not self.enabled or time.monotonic() - self.t0 < self.delay_s:
            return
        frac = done / total if total > 0 else 1.0
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\r{self.label} [{bar:<30}] {done:8.0f} / {total:.0f} s simulated")
        sys.stderr.flush()
        self.shown = True

    def close(self) -> None:
        if self.shown:
            sys.stderr.write("\n")


class Main(click.Group):
    """Turns hdpt errors into one clear message and their exit code (2 = bad input)."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except HdptError as exc:
            click.echo(f"error: {exc}", err=True)
            log_path = getattr(exc, "log_path", None)
            if log_path:
                click.echo(f"the log up to the fault is in {log_path}", err=True)
            ctx.exit(exc.exit_code)
        except KeyboardInterrupt:
            click.echo("\ninterrupted: no partial output was left under a final name", err=True)
            ctx.exit(130)


@click.group(cls=Main)
@click.version_option(__version__, prog_name="hdpt")
def main() -> None:
    """hdpt — heavy-duty powertrain simulator (see README.md)."""


@main.command()
@click.argument("vehicle", type=click.Path(dir_okay=False))
@click.option("--cycle", help="Cycle file or shipped stem (default: the vehicle's default_cycle).")
@click.option("--schedule", help="Schedule file or shipped stem (default: the vehicle's default_schedule).")
@click.option("--alpha", "alpha_deg", type=float, help="Throttle slope angle α in degrees (default: the vehicle file's).")
@click.option("--dt-ms", type=float, default=1.0, show_default=True, help="Time step, ms.")
@click.option("--log-rate-hz", type=float, default=50.0, show_default=True, help="MCAP log rate; 1000 at 1 ms = every step.")
@click.option("--out", "out_dir", default="runs", show_default=True, help="Output directory.")
@click.option("--no-log", is_flag=True, help="Write only the summary, no MCAP log.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON on stdout.")
def run(vehicle, cycle, schedule, alpha_deg, dt_ms, log_rate_hz, out_dir, no_log, as_json):
    """Simulate VEHICLE on a cycle; write <vehicle>-<cycle>-<schedule>.mcap and .summary.json."""
    from hdpt import api
    from hdpt.summary import format_table

    inputs = api.load_inputs(vehicle, cycle, schedule)
    bar = Progress(f"{inputs.vehicle.name}/{inputs.cycle.name}")
    try:
        out = api.run(inputs, alpha_deg=alpha_deg, dt_s=dt_ms / 1e3, log_rate_hz=log_rate_hz, out_dir=out_dir,
                      write_log=not no_log, progress=bar)
    finally:
        bar.close()
    if as_json:
        click.echo(json.dumps(out.summary, indent=2))
    else:
        click.echo(format_table(out.summary))
    for p in (out.mcap_path, out.summary_path):
        if p is not None:
            click.echo(f"wrote {p}", err=as_json)
