"""Every numba compile decorator hdpt uses, with its flags, in one place.

* ``inlined``: a small physics or kernel-phase function. numba inlines it into its caller at the
  IR level, so a phase costs nothing over writing its lines into the loop, yet each phase can be
  called (and tested) on its own from Python.
* ``compiled``: an entry point called from Python (the kernel's segment loop and its helpers). A helper
  that compiled code calls with the whole ``SimParams`` must be ``inlined`` instead: a call passes every
  member of ``P`` as an argument (each array as its pointer, shape and strides), about 300 ns a call
  (tests/unit/test_tooling.py holds every function that takes ``P`` to this).
* ``released``: an entry point that releases the GIL while it runs, so that Python threads can run
  it side by side (the log encoder, ``hdpt.io.encode``).

**numba is imported only when compiled code is first needed.** A decorated function is a
``Deferred`` until then: the plain Python function (``py_func``) and how to compile it. The first
call or attribute access of any of them (``materialize``) imports numba (half a second here), makes
every registered function a numba dispatcher and puts the dispatchers in place of the ``Deferred``
objects in the globals of every loaded ``hdpt`` module, so numba, when it compiles the kernel, sees
dispatchers it can inline. A ``Deferred`` held elsewhere (``from hdpt.model.engine import curves``
in a test) forwards calls and attributes to its dispatcher. A command served by the
ahead-of-time kernel (``hdpt._aot``) never materializes: ``hdpt run`` starts without numba.

All dispatchers cache their machine code on disk (``hdpt._jit_cache`` picks the folder) and compile
without numba's reference-counting runtime (NRT). The kernel allocates nothing, so it needs no NRT;
without it, numba drops the reference-count calls around every array a function touches (about 5 %
of the kernel's time in 0.1). ``_nrt`` is a private numba option: the bounds on numba in
pyproject.toml are tested (tests/unit/test_tooling.py), and if a numba version no longer knows
the option, it is simply not passed (the code is the same, a little slower).

**Division by zero is IEEE's** (``ERROR_MODEL``, numba's ``error_model="numpy"``): x/0 gives ±inf or
NaN instead of raising ZeroDivisionError, so numba drops the zero test and the exception path it
puts around every division (the kernel has about a hundred; the step is 5–7 % faster). Where a
result did not divide by zero it is the same to the last bit. A division by zero is not lost: its
inf or NaN reaches the state, and the kernel's checks (``FAULT_NAN``, ``FAULT_UNSTABLE``) stop the
run as a numerical fault with the time and the state, where ZeroDivisionError would have been a
traceback. The ahead-of-time build (``hdpt._aot_build``) compiles with the same model.
"""

from __future__ import annotations

import sys
import threading
from typing import Any, Callable, TypeVar

from hdpt import _jit_cache

F = TypeVar("F", bound=Callable[..., Any])

_KINDS: dict[str, dict[str, Any]] = {"inlined": {"inline": "always"}, "compiled": {}, "released": {"nogil": True}}


class Deferred:
    """A function numba compiles when compiled code is first needed (``materialize``)."""

    def __init__(self, fn: Callable[..., Any], kind: str):
        self.py_func = fn
        self.kind = kind
        self.dispatcher: Any = None
        self.__name__ = fn.__name__
        self.__qualname__ = fn.__qualname__
        self.__module__ = fn.__module__
        self.__doc__ = fn.__doc__
        self.__wrapped__ = fn

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return (self.dispatcher or _dispatcher(self))(*args, **kwargs)

    def __getattr__(self, name: str) -> Any:  # only for names not set above (signatures, overloads, ...)
        return getattr(_dispatcher(self), name)

    def __repr__(self) -> str:
        return f"<hdpt {self.kind} {self.__module__}.{self.__qualname__}>"


_REGISTRY: list[Deferred] = []
_LOCK = threading.RLock()
_STATE: dict[str, Any] = {"njit": None, "flags": {}}
ERROR_MODEL = "numpy"  # division by zero: IEEE inf/NaN, no ZeroDivisionError (module docstring)


def _knows_nrt_option() -> bool:
    try:
        from numba.core.cpu import CPUTargetOptions

        return "_nrt" in dir(CPUTargetOptions)
    except Exception:  # pragma: no cover - a numba without the private option
        return False


def flags() -> dict[str, Any]:
    """The options every hdpt dispatcher is compiled with (imports numba)."""
    materialize()
    return dict(_STATE["flags"])


def materialized() -> bool:
    """Whether numba has been imported and hdpt's functions made dispatchers in this process."""
    return _STATE["njit"] is not None


def materialize() -> None:
    """Import numba, make every registered function a dispatcher and put the dispatchers in place of
    the ``Deferred`` objects in the globals of the loaded ``hdpt`` modules (once per process)."""
    if _STATE["njit"] is not None:
        return
    with _LOCK:
        if materialized():  # another thread did it while this one waited
            return
        from numba import njit

        _jit_cache.install()  # before any dispatcher exists: their cache folder (hdpt._jit_cache)
        _STATE["flags"] = {"cache": True, "error_model": ERROR_MODEL, **({"_nrt": False} if _knows_nrt_option() else {})}
        for d in _REGISTRY:
            d.dispatcher = njit(**_KINDS[d.kind], **_STATE["flags"])(d.py_func)
        for name, mod in list(sys.modules.items()):
            if name == "hdpt" or name.startswith("hdpt."):
                for key, value in list(vars(mod).items()):
                    if type(value) is Deferred:
                        setattr(mod, key, value.dispatcher)
        _STATE["njit"] = njit


def _dispatcher(d: Deferred) -> Any:
    materialize()
    return d.dispatcher


def _decorate(fn: Callable[..., Any], kind: str) -> Any:
    with _LOCK:
        if _STATE["njit"] is not None:  # a module imported after materialize: a dispatcher at once
            return _STATE["njit"](**_KINDS[kind], **_STATE["flags"])(fn)
        d = Deferred(fn, kind)
        _REGISTRY.append(d)
        return d


def inlined(fn: F) -> F:
    """A function numba inlines into every caller (physics components, kernel phases)."""
    return _decorate(fn, "inlined")


def compiled(fn: F) -> F:
    """An entry point compiled on its own (called from Python)."""
    return _decorate(fn, "compiled")


def released(fn: F) -> F:
    """An entry point that runs without the GIL (threads may call it at once on separate buffers)."""
    return _decorate(fn, "released")
