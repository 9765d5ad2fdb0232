"""The real-time estimator service (``navkf run``): config, daemon loop, Zenoh and log sinks.

Light on import: :mod:`navkf.service.daemon` and :mod:`navkf.service.zenoh_io`
(which import Zenoh) load only when used. See ``docs/service.md``.
"""
