"""The importer registry: which importer reads a file, by driver, suffix and content.

Files are written here (a few bytes of each kind); the DataFlash flight comes from the
writer of ``tests/drivers/test_dataflash.py``. A plug-in importer, known by its suffix only,
is registered for a test through :data:`~navkf.drivers.importer.IMPORTERS`.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import ClassVar

import pytest

from navkf.drivers import importer
from navkf.drivers.importer import (
    MCAP_MAGIC,
    ImportRecord,
    LogImporter,
    RawTopic,
    importer_class,
    is_dataflash_text,
    is_mcap,
    open_importer,
)
from navkf.errors import ConfigError, LogFormatError

os.environ.setdefault("MAVLINK20", "1")
from tests.drivers.test_dataflash import write_flight

TEXT_FMT = b"FMT, 128, 89, FMT, BBnNZ, Type,Length,Name,Format,Columns\r\n"
CANDUMP = b"(1436509052.249713) vcan0 044#2A366C2BBA\n"
DRIVERS_SAID = "drivers with a log importer: can, dataflash, mavlink, ulog"
READABLE = "readable: mcap, asc, bin, blf, log, tlog, trc, ulg"


class FakeImporter(LogImporter):
    """A plug-in importer: its suffix is registered, its driver is not in DRIVER_IMPORTERS."""

    driver: ClassVar[str] = "fake"

    @property
    def raw_topics(self) -> tuple[RawTopic, ...]:
        return ()

    def records(self) -> Iterator[ImportRecord]:
        return iter(())


@pytest.fixture
def fake_suffix(monkeypatch: pytest.MonkeyPatch) -> str:
    monkeypatch.setitem(importer.IMPORTERS, ".fake", (FakeImporter.__module__, "FakeImporter"))
    assert sys.modules[FakeImporter.__module__].FakeImporter is FakeImporter
    return ".fake"


def class_name(path: Path, driver: str | None = None) -> str:
    return importer_class(path, driver).__name__


def test_is_mcap_reads_the_magic_not_the_name(tmp_path: Path) -> None:
    mcap = tmp_path / "log.bin"
    mcap.write_bytes(MCAP_MAGIC + b"\x01rest")
    assert is_mcap(mcap)
    (tmp_path / "short.mcap").write_bytes(MCAP_MAGIC[:-1])
    assert not is_mcap(tmp_path / "short.mcap")
    (tmp_path / "text.mcap").write_bytes(b"plain text\n")
    assert not is_mcap(tmp_path / "text.mcap")
    assert not is_mcap(tmp_path / "missing.mcap")  # cannot be opened: not an MCAP
    assert not is_mcap(tmp_path)  # a folder


@pytest.mark.parametrize(
    "head",
    [
        TEXT_FMT,
        b"FMT,128,89,FMT,BBnNZ,Type,Length,Name,Format,Columns\n",  # no spaces
        b"FMT, 9, 23, X, B, Value\n",  # a one-digit type
        b"\xef\xbb\xbf" + TEXT_FMT,  # a UTF-8 byte order mark first
        b"\r\n\r\n \t" + TEXT_FMT,  # blank lines first
        b"\xef\xbb\xbf\r\n" + TEXT_FMT,
        b"FMT,\t128",  # a tab after the comma
    ],
)
def test_a_dataflash_text_head(head: bytes) -> None:
    assert is_dataflash_text(head)


@pytest.mark.parametrize(
    "head",
    [
        b"",
        b"\r\n \t",
        CANDUMP,
        b"1436509052.249713 1 044 Rx d 5 2A 36 6C 2B BA\n",  # starts with a digit
        b"fmt, 128, 89, FMT\n",  # the record name is upper case
        b"FMT 128, 89\n",
        b"FMT, X, 89\n",  # the type is a number
        b"FMT,,128, 89\n",  # an empty type field
        b"XFMT, 128, 89\n",  # only a BOM and blanks may come first
        b"date,FMT, 128\n",
        b"\xa3\x95\x80\x80\x59FMT\x00",  # a binary DataFlash FMT record
        MCAP_MAGIC,
    ],
)
def test_not_a_dataflash_text_head(head: bytes) -> None:
    assert not is_dataflash_text(head)


def test_the_suffix_chooses_the_importer_whatever_its_case(tmp_path: Path) -> None:
    for name, cls in {
        "a.tlog": "TlogImporter",
        "a.ULG": "UlogImporter",
        "a.bin": "DataflashImporter",
        "a.Bin": "DataflashImporter",
        "a.asc": "CanLogImporter",
        "a.blf": "CanLogImporter",
        "a.trc": "CanLogImporter",
        "a.log": "CanLogImporter",
    }.items():
        assert class_name(tmp_path / name) == cls, name  # a missing file: by its name alone


def test_a_log_suffix_is_read_by_its_content(tmp_path: Path) -> None:
    text = tmp_path / "flight.log"
    text.write_bytes(b"\xef\xbb\xbf" + TEXT_FMT + b"PARM, RATE_RLL_P, 0.15\r\n")
    assert class_name(text) == "DataflashImporter"
    upper = tmp_path / "FLIGHT.LOG"
    upper.write_bytes(TEXT_FMT)
    assert class_name(upper) == "DataflashImporter"
    candump = tmp_path / "bus.log"
    candump.write_bytes(CANDUMP)
    assert class_name(candump) == "CanLogImporter"
    # only the first bytes are read: a DataFlash text log's head, whatever follows
    long_text = tmp_path / "long.log"
    long_text.write_bytes(TEXT_FMT + b"MSG, 1, " + b"x" * 100_000 + b"\r\n")
    assert class_name(long_text) == "DataflashImporter"
    # blank lines first: within the first 4 KiB it is still found, beyond them not
    padded = tmp_path / "padded.log"
    padded.write_bytes(b"\r\n" * 1000 + TEXT_FMT)
    assert class_name(padded) == "DataflashImporter"
    far = tmp_path / "far.log"
    far.write_bytes(b"\r\n" * 2100 + TEXT_FMT)
    assert class_name(far) == "CanLogImporter"
    # ... and a CAN log is not mistaken for one whatever it holds further on
    late = tmp_path / "late.log"
    late.write_bytes(CANDUMP * 200 + TEXT_FMT)
    assert class_name(late) == "CanLogImporter"
    # unreadable: the CAN importer (the suffix's own) says why
    assert class_name(tmp_path / "missing.log") == "CanLogImporter"
    folder = tmp_path / "folder.log"
    folder.mkdir()
    assert class_name(folder) == "CanLogImporter"
    # the content is read only for .log: a text DataFlash log named .tlog stays a tlog
    tlog = tmp_path / "flight.tlog"
    tlog.write_bytes(TEXT_FMT)
    assert class_name(tlog) == "TlogImporter"


def test_a_driver_chooses_the_importer_whatever_the_suffix(tmp_path: Path) -> None:
    candump = tmp_path / "bus.log"
    candump.write_bytes(CANDUMP)
    assert class_name(candump, "dataflash") == "DataflashImporter"
    assert class_name(tmp_path / "x.bin", "mavlink") == "TlogImporter"
    assert class_name(tmp_path / "x.tlog", "ulog") == "UlogImporter"
    assert class_name(tmp_path / "x.ulg", "can") == "CanLogImporter"
    assert class_name(tmp_path / "x.unknown", "dataflash") == "DataflashImporter"


def test_an_unknown_driver_or_suffix_is_one_clear_error(tmp_path: Path) -> None:
    path = tmp_path / "x.bin"
    with pytest.raises(ConfigError) as info:
        importer_class(path, "sim")
    assert str(info.value) == f"{path}: driver 'sim' reads no log file ({DRIVERS_SAID})"
    odd = tmp_path / "x.CSV"
    with pytest.raises(LogFormatError) as fmt:
        importer_class(odd)
    assert str(fmt.value) == f"{odd}: not an MCAP file and no importer for '.csv' ({READABLE})"
    bare = tmp_path / "flight"
    with pytest.raises(LogFormatError) as fmt:
        importer_class(bare)
    assert str(fmt.value) == (
        f"{bare}: not an MCAP file and no importer for 'files without a suffix' ({READABLE})"
    )


def test_open_importer_a_tables_driver_wins_and_options_pass_through(tmp_path: Path) -> None:
    flight = write_flight(tmp_path / "fc.tlog", 1.0)  # a DataFlash .bin, named .tlog
    table = {"driver": "dataflash", "name": "fc", "position_std_m": 4.0}
    with open_importer(flight.path, table) as imp:
        assert type(imp).__name__ == "DataflashImporter"
        assert imp.source == "fc" and imp.options == {"position_std_m": 4.0}
        assert imp.metadata()["source"] == "fc"
    assert table == {"driver": "dataflash", "name": "fc", "position_std_m": 4.0}  # untouched
    named_bin = write_flight(tmp_path / "fc.bin", 1.0)
    with open_importer(named_bin.path) as imp:  # no table: by suffix, the driver's name
        assert type(imp).__name__ == "DataflashImporter" and imp.source == "dataflash"
    with open_importer(named_bin.path, {"name": ""}) as imp:
        assert imp.source == "dataflash"
    with pytest.raises(ConfigError) as info:
        open_importer(flight.path, {"driver": "sim"})
    assert str(info.value) == f"{flight.path}: driver 'sim' reads no log file ({DRIVERS_SAID})"


def test_open_importer_of_a_plug_in_known_by_its_suffix(tmp_path: Path, fake_suffix: str) -> None:
    path = tmp_path / f"x{fake_suffix}"
    assert importer_class(path) is FakeImporter
    with open_importer(path, {"driver": "fake", "name": "p", "speed": 2}) as imp:
        assert type(imp) is FakeImporter
        assert (imp.source, imp.options, imp.path) == ("p", {"speed": 2}, path)
    with open_importer(path) as imp:
        assert type(imp) is FakeImporter and imp.source == "fake"
    # its driver is not one of DRIVER_IMPORTERS: another driver's name is refused
    with pytest.raises(ConfigError) as info:
        open_importer(path, {"driver": "other"})
    assert str(info.value) == f"{path}: driver 'other' reads no log file ({DRIVERS_SAID})"
    with pytest.raises(ConfigError, match="driver 'fake' reads no log file"):
        importer_class(path, "fake")  # not by its driver name alone


def test_an_importer_counts_each_rejection_in_total_and_by_reason(tmp_path: Path) -> None:
    imp = FakeImporter(tmp_path / "x.fake")
    assert imp.source == "fake" and imp.path == tmp_path / "x.fake"
    assert imp.counters == {} and imp.rejected_by_reason == {}
    for reason in ("no_3d_fix", "bad_attitude", "no_3d_fix"):
        imp.reject(reason)
    assert imp.counters == {"rejected": 3}
    assert imp.rejected_by_reason == {"no_3d_fix": 2, "bad_attitude": 1}
    assert imp.describe() == [] and imp.events == [] and imp.damage == []
    assert imp.metadata() == {
        "importer": "FakeImporter",
        "path": str(tmp_path / "x.fake"),
        "source": "fake",
    }
    assert FakeImporter(tmp_path / "y", source="s").source == "s"
