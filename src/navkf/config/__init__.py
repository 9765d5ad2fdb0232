"""Configuration: every key navkf reads from TOML, its parsing, range and default.

One module per concern, one per section; each section's dataclass has
``from_table(table, problems)`` (every problem one line ``<section>.<key>: ...``)
and ``to_table()`` (the effective table ``--check`` prints and logs record):

* :mod:`~navkf.config.ranges`: the range of every numeric key, one table, one check.
* :mod:`~navkf.config.tables`: a TOML table → a typed dataclass by its type hints
  (unknown keys, wrong types, ranges); drivers build their own ``options`` with it.
* :mod:`~navkf.config.toml`: TOML text and files in (one error line, depth-capped) and out.
* :mod:`~navkf.config.names`: the rule for vehicle and source names;
  :mod:`~navkf.config.listen`: the rule for the hosts navkf listens on (Zenoh, Foxglove).
* sections: :mod:`~navkf.config.vehicle`, :mod:`~navkf.config.sources` (the generic part:
  name, ``driver``, the options mapping; each driver parses its own options),
  :mod:`~navkf.config.filter`, :mod:`~navkf.config.zenoh`, :mod:`~navkf.config.log`,
  :mod:`~navkf.config.bus`, :mod:`~navkf.config.foxglove`, :mod:`~navkf.config.ros2`.
* :mod:`~navkf.config.service`: ``navkf run``'s layers (``default.toml`` beside it, the
  user's file, the flags) assembled into one :class:`~navkf.config.service.ServiceConfig`.

The ``[filter]`` dataclasses (:class:`~navkf.estimator.config.NavigatorConfig`,
:class:`~navkf.estimator.model.ErrorStateModel`, :class:`~navkf.core.pipeline.PipelineConfig`)
stay with the estimator and the pipeline: they are what the pure runners take, checked
on construction against :mod:`~navkf.config.ranges`, and the estimator may import nothing
that parses TOML. :mod:`~navkf.config.filter` maps ``[filter]`` keys onto them and back.

This ``__init__`` imports nothing: the submodules sit in different layers of the import
graph (``tests/test_imports.py``): the pure ones (ranges, tables, names, filter, vehicle,
sources, log, bus) below the estimator; toml, listen, zenoh, foxglove and ros2 with data
and I/O; service with the drivers.
"""
