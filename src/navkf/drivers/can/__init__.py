"""CAN bus sources: python-can for the bus, cantools DBC frames or DroneCAN transfers.

* :mod:`~navkf.drivers.can.options`: the ``[sources.<name>]`` keys (:class:`CanOptions`);
* :mod:`~navkf.drivers.can.codec`: frames ⇄ samples (:class:`FrameCodec`, registry by protocol);
* :mod:`~navkf.drivers.can.dbc_codec`: DBC signals by name (shipped ``navkf.dbc`` or a vehicle's);
* :mod:`~navkf.drivers.can.dronecan_codec`: DroneCAN RawIMU / Fix2;
* :mod:`~navkf.drivers.can.driver`: the live ``can`` driver (bus health, reconnect);
* :mod:`~navkf.drivers.can.emulator`: ``navkf sim --to can:INTERFACE:CHANNEL``;
* :mod:`~navkf.drivers.can.logfile`: candump/asc/blf/trc logs as replay sources.

Importing this package does not import python-can or cantools: the modules do.
"""
