"""Exceptions the CLI turns into clear messages and exit codes."""

from __future__ import annotations

from pathlib import Path


class HdptError(Exception):
    """Base class; ``exit_code`` is what the CLI exits with."""

    exit_code = 1


class ConfigError(HdptError):
    """Bad input: names the file, and where known the key path and line."""

    exit_code = 2

    def __init__(self, file: str, problems: list[tuple[str, int | None, str]]):
        self.file = str(file)
        self.problems = problems  # (key path, line or None, message)
        super().__init__(self.format())

    def __reduce__(self):  # so that it crosses a process pool intact
        return (self.__class__, (self.file, self.problems))

    def format(self) -> str:
        lines = []
        for path, line, msg in self.problems:
            where = self.file
            if line is not None:
                where += f":{line}"
            if path:
                where += f": {path}"
            lines.append(f"{where}: {msg}")
        return "\n".join(lines)


class UsageError(HdptError):
    """A bad command-line argument (unknown cycle stem, bad option value)."""

    exit_code = 2


class SimulationFault(HdptError):
    """A numerical fault in the kernel: NaN, engine stall, unstable step."""

    exit_code = 3
    log_path: Path | None = None  # set by hdpt.api.run when it kept the log up to the fault
    log_error: str | None = None  # set by hdpt.api.run when it could not (a full disk)

    def __init__(self, kind: str, time_s: float, state: dict[str, float], detail: str = ""):
        self.kind = kind
        self.time_s = time_s
        self.state = state
        self.detail = detail
        state_txt = ", ".join(f"{k}={v:.6g}" for k, v in state.items())
        msg = f"simulation fault '{kind}' at t = {time_s:.3f} s"
        if detail:
            msg += f": {detail}"
        msg += f" (state: {state_txt})"
        super().__init__(msg)

    def __reduce__(self):  # so that it crosses a process pool intact
        return (self.__class__, (self.kind, self.time_s, self.state, self.detail))


class OutputError(HdptError):
    """The output cannot be written (read-only or full disk); nothing is left under a final name."""

    exit_code = 2


class Interrupted(HdptError):
    """Ctrl-C: says what had finished; nothing half-written is left under a final name."""

    exit_code = 130
