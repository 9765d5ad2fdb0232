"""Power-loss policy ``[log] fsync``: what reaches the disk, and when.

A power cut keeps only what was ``fsync``-ed (or what the kernel happened to write
back). With ``fsync = "chunk"`` every chunk is on the disk before the writer
goes on, and the folder entry once the file exists; with ``"never"`` (the
default) nothing is forced. Checked by recording ``os.fsync`` calls against the
file's size at that moment. The cost is measured by ``benchmarks/soak.py
--fsync-bench`` (docs/reliability.md), not timed here.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from navkf.config.service import load_config
from navkf.logs import LogReader, LogWriter
from navkf.service.daemon import Service
from tests.conftest import free_port
from tests.logs._util import sim_samples


def _record_fsyncs(monkeypatch: pytest.MonkeyPatch) -> list[tuple[str, int]]:
    """Every fsync as (kind, size): ``("file", bytes on disk)`` or ``("dir", 0)``."""
    calls: list[tuple[str, int]] = []
    real = os.fsync

    def fsync(fd: int) -> None:
        st = os.fstat(fd)
        calls.append(("dir", 0) if stat.S_ISDIR(st.st_mode) else ("file", st.st_size))
        real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    return calls


@pytest.mark.parametrize("fsync", [True, False])
def test_every_chunk_is_on_the_disk_before_the_writer_goes_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fsync: bool
) -> None:
    calls = _record_fsyncs(monkeypatch)
    path = tmp_path / "log.mcap"
    chunk_ends: list[int] = []
    with LogWriter(path, chunk_size=16 * 1024, flush_interval_s=None, fsync=fsync) as writer:
        for sample in sim_samples(4.0):
            chunks = writer.counters["chunks"]
            writer.write(sample)
            if writer.counters["chunks"] > chunks:  # this write closed a chunk
                chunk_ends.append(os.path.getsize(path))
    assert len(chunk_ends) >= 5
    with LogReader(path) as reader:
        assert reader.finished and not reader.problems
    if not fsync:
        assert calls == []
        return
    file_sizes = [size for kind, size in calls if kind == "file"]
    # each closed chunk synced at exactly the size it left the file (nothing after it unsynced)
    assert set(chunk_ends) <= set(file_sizes), (chunk_ends, file_sizes)
    assert calls.count(("dir", 0)) == 1  # the new file's name, once
    assert file_sizes[-1] == path.stat().st_size  # the finished file, summary and footer
    assert file_sizes == sorted(file_sizes)


def test_the_config_key_reaches_the_daemons_writer(tmp_path: Path) -> None:
    for word, expected in (("chunk", True), ("never", False)):
        config_path = tmp_path / f"{word}.toml"
        config_path.write_text(
            f'[zenoh]\nlisten = ["tcp/127.0.0.1:{free_port()}"]\n'
            f'[log]\ndir = "{tmp_path / word}"\nfsync = "{word}"\n',
            encoding="utf-8",
        )
        config = load_config(config_path)
        assert config.log.fsync == word and config.table["log"]["fsync"] == word
        sink = Service(config)._open_log()
        try:
            assert sink.writer.fsync is expected
        finally:
            assert sink.close(5.0)
    default = tmp_path / "default.toml"
    default.write_text(f'[log]\ndir = "{tmp_path / "d"}"\n', encoding="utf-8")
    assert load_config(default).log.fsync == "never"
