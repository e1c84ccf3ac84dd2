"""Every numba compile decorator hdpt uses, with its flags, in one place.

* ``inlined``: a small physics or kernel-phase function. numba inlines it into its caller at the
  IR level, so a phase costs nothing over writing its lines into the loop, yet each phase can be
  called (and tested) on its own from Python.
* ``compiled``: an entry point called from Python (the kernel's segment loop and its helpers).
* ``released``: an entry point that releases the GIL while it runs, so that Python threads can run
  it side by side (the log encoder, ``hdpt.io.encode``).

Both cache the machine code on disk (``hdpt._jit_cache`` picks the folder) and compile without
numba's reference-counting runtime (NRT). The kernel allocates nothing, so it needs no NRT; without
it, numba drops the reference-count calls around every array a function touches (about 5 % of
the kernel's time in 0.1). ``_nrt`` is a private numba option: the bounds on numba in
pyproject.toml are tested (tests/unit/test_tooling.py), and if a numba version no longer knows
the option, it is simply not passed (the code is the same, a little slower).
"""

from __future__ import annotations

from typing import Any, Callable, TypeVar

from numba import njit

from hdpt import _jit_cache

F = TypeVar("F", bound=Callable[..., Any])


def _knows_nrt_option() -> bool:
    try:
        from numba.core.cpu import CPUTargetOptions

        return "_nrt" in dir(CPUTargetOptions)
    except Exception:  # pragma: no cover - a numba without the private option
        return False


_jit_cache.install()  # before any hdpt function is decorated: their cache folder (hdpt._jit_cache)
NRT_OPTION = _knows_nrt_option()
FLAGS: dict[str, Any] = {"cache": True, **({"_nrt": False} if NRT_OPTION else {})}


def inlined(fn: F) -> F:
    """A function numba inlines into every caller (physics components, kernel phases)."""
    return njit(inline="always", **FLAGS)(fn)


def compiled(fn: F) -> F:
    """An entry point compiled on its own (called from Python)."""
    return njit(**FLAGS)(fn)


def released(fn: F) -> F:
    """An entry point that runs without the GIL (threads may call it at once on separate buffers)."""
    return njit(nogil=True, **FLAGS)(fn)
