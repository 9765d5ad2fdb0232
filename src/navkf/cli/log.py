"""``navkf log info FILE``, ``navkf log recover FILE -o OUT``, ``navkf log convert IN -o OUT``."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import click

from navkf.cli.flags import check_out_file, force_option, input_file, out_file_option, plural
from navkf.logs.info import WALL_CLOCK_NS, iso_utc, log_info
from navkf.logs.recover import RecoverReport
from navkf.logs.recover import recover as recover_log
from navkf.replay.imports import convert_log, is_mcap, prepared
from navkf.ros2.bag import convert_to_bag

__all__ = ["describe_recovery", "log"]


@click.group("log")
def log() -> None:
    """Inspect, recover and convert logs."""


@log.command("info")
@click.argument("file", type=input_file)
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of text.")
@click.option(
    "--check/--no-check",
    default=True,
    show_default=True,
    help="Decode every navkf message against its schema and count failures by reason.",
)
@click.option("-v", "--verbose", is_flag=True, help="Metadata values in full (e.g. the config).")
@click.option(
    "--config",
    "config_path",
    type=input_file,
    metavar="FILE",
    help="For a foreign log: TOML whose [sources.<name>] table maps its messages.",
)
def info(file: Path, as_json: bool, check: bool, verbose: bool, config_path: Path | None) -> None:
    """Topics, counts, rates, time span, schemas and problems of FILE.

    Reads every message, so it also works on files that were never finished
    and lists what is damaged; decodes every /navkf/... message as replay
    does and counts those that do not decode, by topic and reason. Times are
    seconds from the first message; the absolute start is printed once. Exit
    code 0 even when problems are found (they are listed).

    A foreign log (.tlog, .ulg, .bin, CAN .log/.asc/.blf/.trc) is converted
    first, as by `navkf log convert`: the output says what navkf maps from it
    and lists the converted log (its raw topics hold what was read).
    """
    with prepared(file, config_path) as (path, conversion):
        result = log_info(path, decode=check)
        if as_json:
            out = result.to_dict()
            if conversion is not None:
                out["path"] = str(file)
                out["import"] = {
                    "importer": conversion.importer,
                    "config_origin": conversion.config_origin,
                    "inputs": conversion.inputs,
                    "aids": conversion.aids,
                    "raw": conversion.raw,
                    "mapping": conversion.mapping,
                    "counters": conversion.counters,
                    "rejected_by_reason": conversion.rejected_by_reason,
                    "events": conversion.events,
                    "damage": conversion.damage,
                }
            click.echo(json.dumps(out, indent=2))
            return
        if conversion is not None:
            click.echo(conversion.describe(temporary=True))
            click.echo("as navkf would log it:")
            # the converted file is a temporary one, gone when this returns: name the user's
            result = dataclasses.replace(result, path=f"{file} (converted)")
        click.echo(result.describe(verbose=verbose))


@log.command("convert")
@click.argument("file", type=input_file)
@out_file_option("The sample-bus MCAP file to write.", required=True)
@force_option()
@click.option(
    "--config",
    "config_path",
    type=input_file,
    metavar="FILE",
    help="TOML whose [sources.<name>] table (with the log's driver) maps its messages.",
)
@click.option(
    "--ros2",
    is_flag=True,
    help="Write a ROS 2 bag instead (rosbag2 MCAP: ros2msg schemas, cdr): the log's inputs, "
    "estimates and statuses as standard messages; FILE may also be a navkf MCAP log.",
)
def convert(file: Path, out: Path, force: bool, config_path: Path | None, ros2: bool) -> None:
    """Convert a foreign log into the sample-bus MCAP that replay and report take.

    FILE is chosen by type: MAVLink .tlog, PX4 .ulg, ArduPilot DataFlash .bin,
    CAN .log (candump), .asc, .blf, .trc. OUT holds the mapped /navkf/accel and
    /navkf/position (log time = the foreign log's time), the raw messages on
    their own topics (nothing is lost) and a navkf.import metadata record
    (file, importer, options, mapping). Without --config the defaults map the
    vertical channel; a CAN log needs --config with its DBC mapping unless it
    uses the shipped navkf.dbc.

    With --ros2, OUT is a ROS 2 bag as `ros2 bag record -s mcap` writes one
    (one .mcap file, its metadata inside): /navkf/imu and /navkf/position
    (inputs), /navkf/odometry and /navkf/accel_bias (estimates), /navkf/status
    (diagnostics). A foreign log has inputs only: `navkf replay FILE
    --ros2-bag OUT.mcap` adds the estimates (docs/ros2.md).
    """
    if ros2:
        if out.exists() and out.resolve() == file.resolve():
            raise click.UsageError(f"{out}: the output must not be the file being converted")
        check_out_file(out, force)
        with prepared(file, config_path) as (path, conversion):
            if conversion is not None:
                click.echo(conversion.describe(temporary=True))
            if force:
                out.unlink(missing_ok=True)
            click.echo(convert_to_bag(path, out).describe())
        return
    if is_mcap(file):
        raise click.UsageError(f"{file} is already an MCAP log: replay or report it directly")
    if out.exists() and out.resolve() == file.resolve():
        raise click.UsageError(f"{out}: the output must not be the file being converted")
    check_out_file(out, force)
    summary = convert_log(file, out, config_path=config_path)
    click.echo(summary.describe())


@log.command("recover")
@click.argument("file", type=input_file)
@out_file_option("Where to write the recovered, indexed MCAP file.", required=True)
@force_option()
@click.option(
    "--compression",
    type=click.Choice(["zstd", "lz4", "none"]),
    default="zstd",
    show_default=True,
)
def recover(file: Path, out: Path, force: bool, compression: str) -> None:
    """Rewrite an unfinished, truncated or damaged FILE into a valid OUT.

    Keeps every complete message (byte for byte, in log-time order) with its
    schemas, channels and metadata; prints what was kept and what was lost.
    Exit code 1 when not a single message could be kept (OUT then holds only
    the schemas, channels and metadata).
    """
    if out.exists() and out.resolve() == file.resolve():
        raise click.UsageError(f"{out}: the output must not be the file being recovered")
    check_out_file(out, force)
    report = recover_log(file, out, overwrite=force, compression=compression)
    click.echo(describe_recovery(report))
    if report.kept_messages == 0:
        click.echo(f"navkf: error: nothing recovered: {file} holds no complete message", err=True)
        sys.exit(1)


def describe_recovery(report: RecoverReport) -> str:
    """What ``navkf log recover`` prints: times from the first message kept, no hint to itself."""
    first, last = report.first_ns, report.last_ns
    lines = [f"recovered {report.source} -> {report.output}"]
    kept = plural(report.kept_messages, "message")
    if first is not None and last is not None:
        start = iso_utc(first) if first >= WALL_CLOCK_NS else f"log time {first * 1e-9:.3f} s"
        lines.append(f"  kept {kept}: {(last - first) * 1e-9:.3f} s from {start}")
    else:
        lines.append(f"  kept {kept}")
    lines += [f"    {topic}: {n}" for topic, n in sorted(report.kept.items())]
    state = "finished" if report.source_finished else "not finished (no summary)"
    lines.append(
        f"  source: {state}, {report.source_bytes} bytes, {report.valid_bytes} in complete "
        f"records, {report.discarded_bytes} discarded"
    )
    origin = first if first is not None else 0
    for start_ns, end_ns in report.lost_spans:
        lines.append(
            f"  lost: a chunk covering {(start_ns - origin) * 1e-9:.3f} .. "
            f"{(end_ns - origin) * 1e-9:.3f} s"
        )
    # "unfinished" is what recover is for: the state line says it, without the reader's hint
    shown = [p for p in report.problems if p.kind != "unfinished"]
    lines += [f"  problem [{p.kind}]: {p.reason}" for p in shown]
    total = sum(n for kind, n in report.problem_counts.items() if kind != "unfinished")
    if total > len(shown):
        lines.append(f"  ... and {plural(total - len(shown), 'more problem')}")
    return "\n".join(lines)
