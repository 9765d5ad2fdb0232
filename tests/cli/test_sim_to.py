"""``navkf sim`` with -o or --to: the choice, and the emulator registry's refusals."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from navkf.cli import cli


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ([], "give exactly one of -o FILE"),
        (["-o", "x.mcap", "--to", "mavlink:udpout:127.0.0.1:9"], "give exactly one of -o FILE"),
        (["-o", "x.mcap", "--duration", "1", "--max"], "apply to --to LINK only"),
        (["-o", "x.mcap"], "-o FILE needs --duration S"),
        (["--to", "serial:/dev/null"], "unknown link (known: can:..., mavlink:...)"),
        (["--to", "mavlink"], "expected SCHEME:TARGET"),
    ],
)
def test_usage_errors_are_one_line_and_exit_2(
    tmp_path: Path, args: list[str], message: str
) -> None:
    argv = ["sim", *(str(tmp_path / a) if a.endswith(".mcap") else a for a in args)]
    result = CliRunner().invoke(cli, argv)
    assert result.exit_code == 2, result.output
    assert message in result.output
    assert "Traceback" not in result.output
    assert not (tmp_path / "x.mcap").exists()
