"""Build hook: compile the estimator's hot path with mypyc where a C compiler is present.

The same Python source is compiled (``mypyc``), so there is one implementation:
``NAVKF_PURE=1``, a missing compiler or any build failure gives the pure-Python
package, which passes the same tests (``make unit-pure``; ``make test`` runs both).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

from setuptools import setup
from setuptools.command.build_ext import build_ext

# The per-sample path of Pipeline.feed (live and replay), the wire form every message goes
# through and replay's per-message loop; the config, the seed's array approaches (Monte
# Carlo on NumPy arrays) and everything else stay interpreted.
#
# What compiling asks of this source, in one place (each site has a one-line reminder):
# - Module constants are `Final` (navigator, topics, wire): compiled, they are C statics,
#   not a module-dict lookup per sample.
# - The filter's numbers are `float` and fixed-length float tuples (covariance's `Flat`,
#   `Cross`): compiled, they stay unboxed. That is why the closed-loop filter exists twice:
#   `estimator.approaches.ClosedLoopKF` takes NumPy arrays (one covariance, N Monte Carlo
#   runs at once) and stays interpreted; `estimator.navigator._Filter` is its float-typed
#   twin with the barometer's offset state. The covariance arithmetic is one implementation
#   (`estimator/covariance.py`), each keeps its three lines of mechanization and feedback,
#   and tests/estimator/test_navigator.py holds the two equal bit for bit.
# - A value a user sets is taken as `object` and checked by hand (resample's rate): a
#   compiled `float` parameter would coerce True and refuse "100" with a TypeError before
#   the check could name the setting.
# - Samples reach the wire form as `Any` (wire): a compiled `stamp_ns: int` read would
#   refuse the numpy.int64 a driver may hand over; int()/float() make plain JSON numbers.
# - Hot functions are module-level and called by name (replayer, wire.decode): compiled,
#   those are direct C calls.
HOT_PATH = [
    "src/navkf/estimator/covariance.py",
    "src/navkf/estimator/resample.py",
    "src/navkf/estimator/navigator.py",
    "src/navkf/core/wire.py",
    "src/navkf/replay/replayer.py",
]


def _warn(message: str) -> None:
    print(f"navkf build: {message}; installing the pure-Python estimator", file=sys.stderr)


# The commands that build extension modules: mypyc type-checks the whole hot path when
# it is asked for them, so it is not asked for metadata or an sdist (each setup.py run).
_BUILDS = {"build", "build_ext", "bdist_wheel", "editable_wheel", "develop", "install"}


def _ext_modules() -> list[Any]:
    if os.environ.get("NAVKF_PURE"):
        return []
    if not _BUILDS & set(sys.argv[1:]):
        return []
    try:
        from mypyc.build import mypycify
    except ImportError:
        _warn("mypyc not available")
        return []
    try:
        return list(mypycify(HOT_PATH, opt_level="3"))
    except BaseException as exc:  # mypyc exits on type errors
        _warn(f"mypyc failed ({exc})")
        return []


class OptionalBuildExt(build_ext):
    """Compile if possible; on any failure remove partial outputs and install pure Python."""

    def run(self) -> None:
        try:
            super().run()
        except Exception as exc:
            for output in self.get_outputs():
                Path(output).unlink(missing_ok=True)
            self.extensions = []
            _warn(f"C build failed ({exc})")


setup(ext_modules=_ext_modules(), cmdclass={"build_ext": OptionalBuildExt})
