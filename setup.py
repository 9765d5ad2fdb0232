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
