"""Configuration: every key navkf reads from TOML, its parsing, range and default.

* :mod:`navkf.config.ranges`: the range of every numeric key (one table, one check).
* :mod:`navkf.config.tables`: a TOML table → a typed dataclass, every problem one line.
* :mod:`navkf.config.toml`: TOML text and files in (one error line, depth-capped) and out.
* :mod:`navkf.config.filter`: ``[filter]`` → the estimator's and pipeline's dataclasses,
  which stay there (the estimator is pure and imports nothing that parses TOML).
* :mod:`navkf.config.zenoh`: ``[zenoh]`` (and a client's arguments): endpoints, mutual
  TLS, the ``zenoh.Config`` they make over ``zenoh-default.json5``, the session opened.

This ``__init__`` imports nothing: its submodules sit in different layers of the
import graph (``tests/test_imports.py``), the pure ones below the estimator.
"""
