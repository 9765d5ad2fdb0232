"""`navkf echo`'s rate display: the real rate from the first value shown."""

from __future__ import annotations

import pytest

from navkf.cli.echo import RateMeter, format_line
from navkf.core.samples import Estimate


def test_a_start_up_burst_shows_no_rate_then_the_real_one() -> None:
    meter = RateMeter()
    # what Zenoh had queued arrives 1.5 ms apart (the old display said 648 msg/s), then 100 Hz
    times = [0.0, 0.0015, 0.003] + [0.003 + 0.01 * k for k in range(1, 400)]
    rates = [meter.add(t) for t in times]
    assert all(r is None for r in rates[:50])  # less than 0.5 s of arrivals: no rate yet
    shown = [r for r in rates if r is not None]
    assert shown, "a rate must appear after 0.5 s"
    assert all(95.0 < r < 106.0 for r in shown), (min(shown), max(shown))
    assert shown[-1] == pytest.approx(100.0, rel=1e-6)  # the burst has left the 2 s window


def test_a_slow_stream_reads_its_rate() -> None:
    meter = RateMeter()
    rates = [meter.add(float(k)) for k in range(6)]  # status at 1 Hz
    assert rates[0] is None and rates[1:] == pytest.approx([1.0] * 5)


def test_format_line_shows_the_rate_only_when_known() -> None:
    estimate = Estimate(1_000_000_000, 3, 1.0, 0.5, 0.01, 1.0, 0.1, 0.01, "ok")
    assert "msg/s" not in format_line("car", estimate, None)
    assert format_line("car", estimate, 99.96).endswith("  100.0 msg/s")
