"""MCAP logs of navkf samples: write, read, inspect, recover.

The wire form of each message is :mod:`navkf.core.wire`; ``docs/logs.md`` lists the
API and ``docs/wire-contract.md`` the message contract.
"""

from navkf.logs.info import LogInfo, TopicInfo, log_info
from navkf.logs.reader import ChunkInfo, LogProblem, LogReader, RawMessage, read_samples
from navkf.logs.recover import RecoverReport, recover
from navkf.logs.source import LogSource, Record
from navkf.logs.writer import LogWriter, rotated_path

__all__ = [
    "ChunkInfo",
    "LogInfo",
    "LogProblem",
    "LogReader",
    "LogSource",
    "LogWriter",
    "RawMessage",
    "Record",
    "RecoverReport",
    "TopicInfo",
    "log_info",
    "read_samples",
    "recover",
    "rotated_path",
]
