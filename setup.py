"""setuptools' build of hdpt, with one step more: the kernel compiled ahead of time into the package.

After the package's files are laid out, ``hdpt._aot_build.build`` compiles the compiled entry points
(the kernel, the log encoder and scanner, the plant's and controller's steps) with numba's ahead-of-time
compiler into extension modules beside them, so that ``hdpt run`` starts without numba (hdpt/_aot.py).
It takes about a minute here. If it fails, the install goes on without them and hdpt compiles the same
code with numba's JIT at its first run, as a checkout does. Editable installs skip it (a checkout's
sources change; ``python -m hdpt._aot_build hdpt`` builds it in place, and an edit retires it).
The metadata is in pyproject.toml.
"""

import sys
import time
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py
from setuptools.dist import Distribution

ROOT = Path(__file__).resolve().parent


class BuildPyWithKernel(build_py):
    def run(self) -> None:
        super().run()
        if self.dry_run or getattr(self, "editable_mode", False):
            return
        for old in (Path(self.build_lib) / "hdpt").glob("_native*"):  # an earlier build's, never packed with this one
            old.unlink()
        sys.path.insert(0, str(ROOT))
        t0 = time.perf_counter()
        try:
            from hdpt._aot_build import build

            built = build(Path(self.build_lib) / "hdpt")
            print(f"hdpt: ahead-of-time kernel {', '.join(p.name for p in built)} built in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
        except Exception as exc:  # noqa: BLE001 — the JIT serves instead
            print(
                f"warning: hdpt's ahead-of-time kernel was not built ({type(exc).__name__}: {exc}); hdpt compiles it with numba's JIT at its first run instead",
                file=sys.stderr,
            )
        finally:
            sys.path.remove(str(ROOT))


class PlatformDistribution(Distribution):
    """A wheel holding the compiled kernel is for one platform and Python (not ``py3-none-any``)."""

    def has_ext_modules(self) -> bool:
        return True


setup(cmdclass={"build_py": BuildPyWithKernel}, distclass=PlatformDistribution)
