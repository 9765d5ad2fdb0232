"""``navkf replay``: re-run a logged MCAP through the estimator, or verify it."""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import click

from navkf.cli.flags import (
    check_out_dir,
    check_out_file,
    dask_option,
    force_option,
    input_file,
    jobs_option,
    out_file_option,
)
from navkf.core.topics import ESTIMATE_TOPIC, SMOOTHED_TOPIC, TRUTH_TOPIC
from navkf.estimator.approaches import APPROACHES
from navkf.logs.source import LogSource
from navkf.replay.imports import damage_line, is_mcap, prepared, require_mapped
from navkf.ros2.bag import convert_to_bag

__all__ = ["replay"]

_MAX_PROBLEM_LINES = 5


def _speed(ctx: click.Context, param: click.Parameter, value: float | None) -> float | None:
    if value is not None and not (value > 0 and value < float("inf")):
        raise click.BadParameter(f"must be a finite number > 0, got {value:g}")
    return value


def _progress_bar(enabled: bool | None) -> Callable[[int, int], Callable[[int], None]] | None:
    """A tqdm bar in seconds of log time on stderr; tqdm hides it when stderr is no terminal."""
    if enabled is False:
        return None

    def make(start_ns: int, end_ns: int) -> Callable[[int], None]:
        from tqdm import tqdm

        total_s = max((end_ns - start_ns) * 1e-9, 0.0)
        bar = tqdm(
            total=round(total_s, 1),
            unit="s",
            unit_scale=False,
            desc="replay",
            file=sys.stderr,
            disable=None if enabled is None else False,
            delay=0.5,  # short replays never show a bar
            leave=False,
            bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} s of log "
            "[{elapsed}<{remaining}, {rate_fmt}]",
        )
        done = [0.0]

        def tick(log_time_ns: int) -> None:
            reached = round(min(max((log_time_ns - start_ns) * 1e-9, 0.0), total_s), 1)
            if reached > done[0]:
                bar.update(reached - done[0])
                done[0] = reached
            if reached >= round(total_s, 1):
                bar.close()

        return tick

    return make


def _report_problems(counts: dict[str, int], lines: list[str], source: Path) -> None:
    if not counts:
        return
    listed = ", ".join(f"{kind} {n}" for kind, n in counts.items())
    click.echo(f"navkf: warning: {source}: problems in the log: {listed}", err=True)
    for line in lines[:_MAX_PROBLEM_LINES]:
        click.echo(f"  {line}", err=True)
    if len(lines) > _MAX_PROBLEM_LINES:
        click.echo(f"  ... ({len(lines) - _MAX_PROBLEM_LINES} more listed)", err=True)


@click.command("replay")
@click.argument("sources", nargs=-1, required=True, type=input_file)
@click.option(
    "--speed",
    type=float,
    callback=_speed,
    help="Pace by the log's timestamps at SPEED × real time (1 = as recorded).",
)
@click.option("--max", "max_speed", is_flag=True, help="As fast as possible (the default).")
@out_file_option(
    "Output MCAP (default: SOURCE with .replay.mcap); with several SOURCEs, the folder their "
    "<name>.replay.mcap go to."
)
@force_option()
@click.option(
    "--approach",
    type=click.Choice(list(APPROACHES)),
    help="Estimator to run (default: the log's recorded config, else closed_loop).",
)
@click.option(
    "--config",
    "config_path",
    type=input_file,
    metavar="FILE",
    help="TOML whose [filter] table configures the estimator (as for `navkf run`) and, for a "
    "foreign log, whose [sources.<name>] table maps its messages.",
)
@click.option(
    "--verify",
    is_flag=True,
    help="Replay in memory and compare with the log's recorded estimates; exit 1 on mismatch.",
)
@click.option("--no-truth", is_flag=True, help=f"Do not copy {TRUTH_TOPIC} into the output.")
@click.option(
    "--smooth",
    is_flag=True,
    help=f"Also write {SMOOTHED_TOPIC}: the fixed-interval RTS smoother over the closed-loop "
    f"filter's steps (same schema as {ESTIMATE_TOPIC}).",
)
@click.option(
    "--ros2-bag",
    "ros2_bag",
    metavar="FILE",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Also write the replay as a ROS 2 bag (rosbag2 MCAP, cdr): inputs, estimates, "
    "statuses as standard messages (docs/ros2.md).",
)
@click.option(
    "--progress/--no-progress",
    default=None,
    help="Progress bar on stderr (default: only when stderr is a terminal).",
)
@jobs_option("the replays of several SOURCEs")
@dask_option("the replays of several SOURCEs")
def replay(
    sources: tuple[Path, ...],
    speed: float | None,
    max_speed: bool,
    out: Path | None,
    force: bool,
    approach: str | None,
    config_path: Path | None,
    verify: bool,
    no_truth: bool,
    smooth: bool,
    ros2_bag: Path | None,
    progress: bool | None,
    jobs: int,
    dask: str | None,
) -> None:
    """Re-run the inputs of a log (or of several) through the estimator.

    Feeds /navkf/accel and /navkf/position to the pipeline in log-time order
    (the processing order of the run that wrote SOURCE) and writes a new,
    self-contained log: the inputs, the truth, every estimate and a status per
    second of sensor time. Same log and config: bit-identical estimates.

    SOURCE may also be a log of another tool, chosen by its type: MAVLink
    .tlog, PX4 .ulg, ArduPilot DataFlash .bin, CAN .log/.asc/.blf/.trc. It is
    first converted as by `navkf log convert` (the mapping from --config's
    [sources] table with that driver, else the defaults: the vertical
    channel), and the output keeps its raw messages out (convert keeps them).

    With --ros2-bag FILE the output log is also written as a ROS 2 bag, as
    `ros2 bag record -s mcap` would: /navkf/imu, /navkf/position,
    /navkf/odometry, /navkf/accel_bias, /navkf/status.

    With --verify nothing is written: the estimates SOURCE recorded are
    compared field by field with the replayed ones; the first mismatch is
    printed and the exit code is 1 (0 when identical). --approach with
    --verify must be the approach SOURCE recorded (else a usage error).

    Several SOURCEs (`navkf replay A.mcap B.ulg ... -o DIR`): each is replayed
    as above, at max speed, into DIR/<name>.replay.mcap, as independent jobs
    on --jobs N worker processes or a --dask cluster; the summaries are
    printed in the order given, and the exit code is 1 if any failed.
    """
    from navkf.replay import (
        default_out_path,
        recorded_approach,
        replay_log,
        resolve_filter,
        verify_log,
    )
    from navkf.replay.smooth import smooth_log

    if jobs > 1 and dask is not None:
        raise click.UsageError("--jobs and --dask exclude each other")
    if len(sources) > 1 or jobs > 1 or dask is not None:
        _replay_many(
            sources, out, force, approach, config_path, verify, speed, no_truth, smooth, jobs, dask
        )
        return
    source = sources[0]
    if speed is not None and max_speed:
        raise click.UsageError("--speed and --max exclude each other")
    if smooth and verify:
        raise click.UsageError("--smooth writes a log, --verify writes nothing: pick one")
    if ros2_bag is not None and verify:
        raise click.UsageError("--ros2-bag writes a bag, --verify writes nothing: pick one")
    if verify:
        if not is_mcap(source):
            raise click.UsageError(
                f"--verify compares with the estimates a navkf log recorded; {source} is not an "
                "MCAP log: replay it (the output is one), then --verify that"
            )
        if out is not None or speed is not None:
            raise click.UsageError("--verify writes nothing and does not pace: drop --out/--speed")
        recorded = None
        if approach is not None:
            with LogSource(source) as log:
                recorded = recorded_approach(log)
        if recorded is not None and recorded != approach:
            raise click.UsageError(
                f"{source} recorded {recorded} estimates; --verify compares like with like, so "
                f"--approach {approach} cannot match. Drop --approach to verify, or replay "
                f"without --verify to write {approach} estimates to a new log"
            )
        result = verify_log(source, config_path=config_path, approach=approach)
        click.echo(result.describe())
        _report_problems(result.problem_counts, result.problems, source)
        if not result.identical:
            sys.exit(1)
        return

    target = out if out is not None else default_out_path(source)
    check_out_file(target, force)  # the summary below names it: printed once
    damaged = ""
    if ros2_bag is not None:
        check_out_file(ros2_bag, force)
        if ros2_bag.resolve() in (target.resolve(), source.resolve()):
            raise click.UsageError(f"{ros2_bag}: the bag must be a file of its own")
    with prepared(source, config_path) as (log_path, conversion):
        if conversion is not None:
            click.echo(conversion.describe(temporary=True))
            require_mapped(conversion)
            if conversion.damage:
                damaged = damage_line(conversion, f"the rest is replayed into {target}")
        # open once up front: a missing file or a non-MCAP fails here with one line
        with LogSource(log_path) as log:
            log.require_inputs()
            setup = resolve_filter(config_path, log.metadata, approach)
        if smooth and setup.approach != "closed_loop":
            raise click.UsageError(
                f"--smooth smooths the closed-loop filter; the approach is {setup.approach}"
            )
        summary = replay_log(
            log_path,
            target,
            setup=setup,
            speed=speed,
            progress=_progress_bar(progress),
            copy_truth=not no_truth,
            label=source,
        )
    smoothed = None
    if smooth:
        try:
            smoothed = smooth_log(target, setup).describe()
        except BaseException:  # Ctrl-C, a failure: no output without what was asked for
            target.unlink(missing_ok=True)
            raise
    # only now "wrote OUT": with --smooth, a Ctrl-C while smoothing removes OUT again
    click.echo(summary.describe())
    if smoothed is not None:
        click.echo(smoothed)
    if ros2_bag is not None:
        if force:
            ros2_bag.unlink(missing_ok=True)
        click.echo(convert_to_bag(target, ros2_bag).describe())
    if summary.speed is not None:
        click.echo(
            f"  pacing: first to last input {summary.paced_s:.3f} s of wall time for "
            f"{summary.log_span_s:.3f} s of log; latest release {summary.max_late_s * 1e3:.2f} ms "
            "after its deadline"
        )
    _report_problems(summary.problem_counts, summary.problems, source)
    if damaged:  # a part of the log is gone: not a clean replay, whatever the rest did
        click.echo(f"navkf: error: {damaged}", err=True)
        sys.exit(1)


def _replay_many(
    sources: tuple[Path, ...],
    out: Path | None,
    force: bool,
    approach: str | None,
    config_path: Path | None,
    verify: bool,
    speed: float | None,
    no_truth: bool,
    smooth: bool,
    jobs: int,
    dask: str | None,
) -> None:
    """Several SOURCEs, or any with --jobs/--dask: one job per log (navkf.replay.many)."""
    from navkf.replay.many import out_paths, replay_to
    from navkf.util.batch import Batch

    if verify or speed is not None:
        raise click.UsageError(
            "several SOURCEs (or --jobs/--dask) replay at max speed: drop --verify/--speed"
        )
    if out is None:
        raise click.UsageError("several SOURCEs (or --jobs/--dask) need -o DIR")
    check_out_dir(out, force)
    targets = out_paths(list(sources), out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = None if config_path is None else str(config_path)
    calls = [
        (str(s), str(t), cfg, approach, smooth, not no_truth)
        for s, t in zip(sources, targets, strict=True)
    ]
    with Batch(jobs, dask) as batch:
        results = batch.map(replay_to, calls)
    failed = 0
    for job in results:
        if job.ok:
            click.echo(job.text)
        else:
            failed += 1
            click.echo(f"navkf: {job.text}", err=True)
    click.echo(f"replayed {len(results) - failed} of {len(results)} logs into {out}")
    if failed:
        sys.exit(1)
