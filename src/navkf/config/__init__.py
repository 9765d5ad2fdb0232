"""Configuration: every key navkf reads from TOML, its parsing, range and default.

* :mod:`navkf.config.ranges`: the range of every numeric key (one table, one check).
* :mod:`navkf.config.tables`: a TOML table → a typed dataclass, every problem one line.

This ``__init__`` imports nothing: its submodules sit in different layers of the
import graph (``tests/test_imports.py``), the pure ones below the estimator.
"""
