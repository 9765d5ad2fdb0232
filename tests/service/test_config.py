"""`navkf run` configuration: defaults, layering, every problem reported, --check round trip."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest

from navkf.config.filter import filter_keys, pipeline_config_from_toml
from navkf.config.ranges import RANGES, Range
from navkf.config.service import Overrides, load_config
from navkf.config.toml import dump_toml
from navkf.core.pipeline import PipelineConfig
from navkf.errors import ConfigError
from navkf.estimator.model import STANDARD_GRAVITY_MPS2
from navkf.replay.filter_setup import resolve_filter

REPO = Path(__file__).resolve().parents[2]


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "navkf.toml"
    path.write_text(text, encoding="utf-8")
    return path


def problems_of(path: Path | None, overrides: Overrides | None = None) -> list[str]:
    with pytest.raises(ConfigError) as info:
        load_config(path, overrides)
    return info.value.problems


def test_embedded_default_is_the_live_simulator_on_loopback() -> None:
    config = load_config()
    assert config.vehicle == "demo"
    assert [(s.name, s.driver) for s in config.sources] == [("sim", "sim")]
    assert config.zenoh.listen == ("tcp/127.0.0.1:7447",)
    assert config.zenoh.connect == ()
    assert config.zenoh.config_file is None
    assert config.log.enabled
    # the embedded [filter] is the seed's model: the estimator's own defaults
    assert config.pipeline == PipelineConfig()


def test_filter_datasheet_units_are_converted_to_si(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        """
        [filter]
        vrw_mg_per_rthz = 2
        bias_instability_mg = 3.5
        bias_tau_s = 12.0
        position_std_m = 1.5
        discretization = "van_loan"
        nis_gate = 9.0
        """,
    )
    nav = load_config(path).pipeline.navigator
    accel = nav.model.accel
    assert math.isclose(accel.vrw_mps2_per_rthz, 2e-3 * STANDARD_GRAVITY_MPS2, rel_tol=1e-15)
    assert math.isclose(accel.bias_instability_mps2, 3.5e-3 * STANDARD_GRAVITY_MPS2, rel_tol=1e-15)
    assert accel.bias_tau_s == 12.0
    assert nav.model.position_std_m == 1.5
    assert nav.model.discretization == "van_loan"
    assert nav.nis_gate == 9.0


def test_user_sources_replace_the_default_and_other_sections_merge(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        """
        [vehicle]
        name = "rover-7"
        [sources.left]
        driver = "sim"
        seed = 4
        aid_latency_s = 0.2
        [zenoh]
        connect = ["tcp/127.0.0.1:7448"]
        """,
    )
    config = load_config(path)
    assert config.vehicle == "rover-7"
    assert [s.name for s in config.sources] == ["left"]
    assert config.sources[0].options == {"seed": 4, "aid_latency_s": 0.2}
    assert config.zenoh.listen == ("tcp/127.0.0.1:7447",)  # default kept
    assert config.zenoh.connect == ("tcp/127.0.0.1:7448",)
    assert config.zenoh.explicit == frozenset({"connect"})


def test_flags_override_the_file(tmp_path: Path) -> None:
    path = write(tmp_path, '[vehicle]\nname = "a"\n[log]\ndir = "x"\n')
    config = load_config(
        path,
        Overrides(
            vehicle="b",
            log_dir=str(tmp_path / "logs"),
            no_log=True,
            listen=("tcp/127.0.0.1:9000",),
            sim={"profile": "static", "seed": 9},
            duration_s=2.5,
        ),
    )
    assert config.vehicle == "b"
    assert config.log.dir == tmp_path / "logs"
    assert not config.log.enabled
    assert config.zenoh.listen == ("tcp/127.0.0.1:9000",)
    assert config.sources[0].options["profile"] == "static"
    assert config.sources[0].options["seed"] == 9
    assert config.duration_s == 2.5


def test_every_problem_is_reported_once_with_its_key(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        """
        [vehicle]
        name = "a/b"
        [sources.s1]
        driver = "sim"
        seed = "x"
        bogus = 1
        [sources.s2]
        driver = "nope"
        [filter]
        rate_hz = "fast"
        gate = 3
        [zenoh]
        listen = ["garbage"]
        [log]
        rotate_mb = -1
        color = "red"
        [bus]
        size = 0
        [extra]
        x = 1
        """,
    )
    problems = problems_of(path)
    expected_keys = [
        "extra",
        "vehicle.name",
        "sources.s1.seed",
        "sources.s1.bogus",
        "sources.s2",
        "filter.gate",
        "filter.rate_hz",
        "zenoh.listen[0]",
        "log.color",
        "log.rotate_mb",
        "bus.size",
    ]
    assert len(problems) == len(expected_keys), problems
    for key in expected_keys:
        assert sum(p.startswith(f"{path}: {key}:") for p in problems) == 1, (key, problems)
    assert any("unknown driver 'nope'" in p for p in problems)


def test_wildcard_listen_addresses_are_refused() -> None:
    # Any protocol: an unspecified address would listen on every interface.
    for endpoint in ("udp/0.0.0.0:7447", "tls/[::]:7447"):
        problems = problems_of(None, Overrides(listen=(endpoint,)))
        assert len(problems) == 1 and "every interface" in problems[0], problems


def test_sim_flags_need_a_sim_source(tmp_path: Path) -> None:
    path = write(tmp_path, '[sources.log]\ndriver = "sim"\n')
    load_config(path, Overrides(sim={"seed": 1}))  # fine: a sim source
    problems = problems_of(
        write(tmp_path, '[sources.x]\ndriver = "nope"\n'),
        Overrides(sim={"seed": 1}),
    )
    assert any(": --sim-seed: no [sources" in p for p in problems), problems


def test_unreadable_and_malformed_files(tmp_path: Path) -> None:
    assert "cannot open config (No such file" in problems_of(tmp_path / "absent.toml")[0]
    assert "invalid TOML" in problems_of(write(tmp_path, "[vehicle\n"))[0]


def test_zenoh_config_file_must_exist_and_parse(tmp_path: Path) -> None:
    problems = problems_of(None, Overrides(zenoh_config=str(tmp_path / "none.json5")))
    assert any("zenoh.config_file" in p for p in problems), problems
    bad = tmp_path / "bad.json5"
    bad.write_text("{ nonsense_key: 1 }")
    problems = problems_of(None, Overrides(zenoh_config=str(bad)))
    assert len(problems) == 1 and "nonsense_key" in problems[0], problems


def test_check_output_is_a_fixed_point(tmp_path: Path) -> None:
    """The effective config printed by --check, fed back as --config, prints itself again."""
    path = write(tmp_path, '[vehicle]\nname = "car"\n[filter]\nnis_gate = 25.0\n')
    first = dump_toml(load_config(path).table)
    parsed = tomllib.loads(first)
    assert parsed["vehicle"]["name"] == "car"
    assert parsed["filter"]["nis_gate"] == 25.0
    again = write(tmp_path, first)
    assert dump_toml(load_config(again).table) == first


def _doc_rows() -> dict[str, list[str]]:
    """``{key: [type, default, range, meaning]}`` of docs/service.md's key tables."""
    doc = (REPO / "docs" / "service.md").read_text(encoding="utf-8")
    rows: dict[str, list[str]] = {}
    for line in doc.splitlines():
        if line.startswith("| `") and line.count(" | ") >= 4:
            cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
            rows[cells[0].strip("`")] = cells[1:]
    return rows


def _leaves(prefix: str, table: dict[str, object]) -> dict[str, object]:
    """``{dotted key: value}`` of a table's leaves (sub-tables such as ``[filter.aids.gps]``)."""
    out: dict[str, object] = {}
    for key, value in table.items():
        if isinstance(value, dict):
            out |= _leaves(f"{prefix}.{key}", value)
        else:
            out[f"{prefix}.{key}"] = value
    return out


def _numeric_keys() -> dict[str, object]:
    """``{documented key: default}`` of every key of the config with a number default."""
    table = load_config().table
    out: dict[str, object] = {}
    for section in ("filter", "log", "bus", "ros2"):
        out |= _leaves(section, table[section])
    out |= {f"sources.<name>.{k}": v for k, v in table["sources"]["sim"].items()}
    # optional keys, unset by default (absent from the effective table)
    out |= {"filter.initial_position_m": 0.0, "filter.initial_bias_std_mps2": 1.0}
    out |= {"sources.<name>.duration_s": 1.0}
    return {k: v for k, v in out.items() if isinstance(v, int | float) and not isinstance(v, bool)}


def test_every_key_is_documented() -> None:
    rows = _doc_rows()
    table = load_config().table
    keys = list(_leaves("filter", table["filter"]))
    keys += [f"filter.{k}" for k in filter_keys() if not isinstance(table["filter"].get(k), dict)]
    for section in ("vehicle", "zenoh", "log", "bus", "ros2"):
        keys += [f"{section}.{k}" for k in table[section]]
    keys += ["zenoh.config_file"]
    keys += [f"sources.<name>.{k}" for k in ("driver", *table["sources"]["sim"])]
    missing = [k for k in keys if k not in rows]
    assert not missing, f"docs/service.md lacks rows for {missing}"


def test_every_numeric_key_has_a_range_and_the_docs_show_it() -> None:
    rows = _doc_rows()
    numeric = _numeric_keys()
    assert len(numeric) >= 40, sorted(numeric)  # [filter] alone has 29
    for key in numeric:
        leaf = key.rsplit(".", 1)[-1]
        assert leaf in RANGES, f"{key}: no range in navkf.config.ranges.RANGES"
        assert rows[key][2] == RANGES[leaf].text(), (key, rows[key][2])
    for key, cells in rows.items():  # and nothing else claims one
        if key not in numeric:
            assert cells[2] == "—", (key, cells[2])


def test_defaults_lie_inside_their_ranges() -> None:
    for key, value in _numeric_keys().items():
        assert RANGES[key.rsplit(".", 1)[-1]].problem(value) is None, (key, value)


# finite but absurd values that once passed --check and crashed the filter (issue 8)
ABSURD = {
    "max_dead_reckoning_s": 1e300,
    "reset_after_s": 1e300,
    "max_aid_delay_s": 1e300,
    "degraded_hold_s": 1e300,
    "max_time_jump_s": 1e300,
    "initial_position_std_m": 1e200,
    "bias_instability_mg": 1e160,
    "vrw_mg_per_rthz": 1e200,
}


def test_absurd_finite_values_are_one_problem_each(tmp_path: Path) -> None:
    body = "".join(f"{k} = {v!r}\n" for k, v in ABSURD.items())
    path = write(
        tmp_path, "[filter]\n" + body + "[log]\nrotate_s = 1e300\n[bus]\nsize = 10000001\n"
    )
    problems = problems_of(path)
    expected = [f"filter.{k}" for k in ABSURD] + ["log.rotate_s", "bus.size"]
    assert len(problems) == len(expected), problems
    for key in expected:
        (line,) = [p for p in problems if p.startswith(f"{path}: {key}: must be ")]
        leaf = key.rsplit(".", 1)[-1]
        assert RANGES[leaf].text() in line, line


def _set(key: str, value: float) -> dict[str, dict[str, object]]:
    """A user table setting ``key`` (documented spelling) plus what its cross-checks need."""
    section, _, leaf = key.rpartition(".")
    companions: dict[str, dict[str, float]] = {
        "accel_timeout_s": {"max_time_jump_s": 3600.0},
        "max_time_jump_s": {"accel_timeout_s": value if 0 < value < 0.2 else 0.2},
        "aid_timeout_s": {"max_dead_reckoning_s": math.inf},
        "max_dead_reckoning_s": {"aid_timeout_s": value if 0 < value < 3.0 else 3.0},
        "initial_position_m": {"max_abs_position_m": math.inf},
        "aid_rate_hz": {"rate_hz": 10_000.0},
        "rate_hz": {"aid_rate_hz": 1.0},
    }
    values = {leaf: value, **companions.get(leaf, {})}
    if section == "sources.<name>":
        return {"sources": {"sim": {"driver": "sim", **values}}}
    top, *inner = section.split(".")
    if leaf == "delay_s":  # an aid's delay must be within the history kept
        return {top: {"max_aid_delay_s": 60.0, inner[0]: {inner[1]: values}}}
    for name in reversed(inner):  # a sub-table: [filter.aids.gps], [filter.zero_velocity]
        values = {name: values}
    return {top: values}


def _problems_with(tmp_path: Path, key: str, value: float) -> list[str]:
    text = dump_toml(_set(key, value))
    try:
        load_config(write(tmp_path, text))
    except ConfigError as exc:
        return exc.problems
    return []


def _inside_and_outside(r: Range) -> list[tuple[float, bool]]:
    """Values at and just beyond each bound, with whether they must be accepted."""
    step_low = 1 if r.integer else max(abs(r.low) * 1e-6, 1e-12)
    step_high = 1 if r.integer else abs(r.high) * 1e-6
    low_in = r.low + step_low if r.low_open else r.low
    high_in = r.high - step_high if r.high_open else r.high
    low_out = r.low if r.low_open else r.low - step_low
    high_out = r.high if r.high_open else r.high + step_high
    return [(low_in, True), (high_in, True), (low_out, False), (high_out, False)]


def test_every_range_holds_on_both_sides_and_inf_only_means_never(tmp_path: Path) -> None:
    """Each numeric key: its bounds accepted, just beyond refused; inf iff it means never."""
    checked = 0
    for key in _numeric_keys():
        r = RANGES[key.rsplit(".", 1)[-1]]
        cases = [*_inside_and_outside(r), (math.inf, r.never), (math.nan, False)]
        for value, ok in cases:
            if r.integer and not math.isfinite(value):
                continue  # TOML inf/nan are floats: refused as "expected an integer"
            problems = _problems_with(tmp_path, key, int(value) if r.integer else value)
            assert (problems == []) is ok, (key, value, problems)
            if not ok:
                assert len(problems) == 1 and key.split(".")[-1] in problems[0], problems
            checked += 1
    assert checked >= 40 * 4


def test_filter_rate_hz_is_the_model_rate_and_rate_hz_is_gone(tmp_path: Path) -> None:
    problems = problems_of(write(tmp_path, "[filter]\nrate_hz = 7.0\n"))
    assert len(problems) == 1 and "filter.rate_hz: unknown key" in problems[0], problems
    config = load_config(write(tmp_path, "[filter]\nfilter_rate_hz = 50.0\n"))
    assert config.pipeline.filter_rate_hz == 50.0
    assert config.pipeline.navigator.model.rate_hz == 50.0
    assert "rate_hz" not in config.table["filter"]


def test_pipeline_config_round_trips_through_the_effective_toml(tmp_path: Path) -> None:
    """What a live log stores (config_toml) gives replay the same PipelineConfig."""
    path = write(tmp_path, '[filter]\nnis_gate = 9.0\ndiscretization = "van_loan"\n')
    config = load_config(path)
    assert pipeline_config_from_toml(dump_toml(config.table)) == config.pipeline
    with pytest.raises(ConfigError, match=r"filter\.nis_gate"):
        pipeline_config_from_toml('[filter]\nnis_gate = "x"\n')


def test_replay_filter_parser_reports_each_problem_once() -> None:
    with pytest.raises(ConfigError) as info:
        pipeline_config_from_toml('[filter]\nvrw_mg_per_rthz = "x"\nnis_gate = "y"\n')
    problems = info.value.problems
    assert len(problems) == 2, problems
    assert problems[0].startswith("filter.vrw_mg_per_rthz: expected a number")
    assert problems[1].startswith("filter.nis_gate: expected a number")


def test_a_log_recorded_with_the_retired_rate_hz_still_replays(tmp_path: Path) -> None:
    """Old live logs carry `rate_hz` in config_toml: dropped (it changed nothing), the rest kept."""
    recorded = {"navkf.service": {"config_toml": "[filter]\nrate_hz = 7.0\nnis_gate = 9.0\n"}}
    setup = resolve_filter(metadata=recorded)
    assert setup.pipeline.navigator.nis_gate == 9.0
    assert "rate_hz" not in setup.table
    # a user's file is not a recording: there it is an unknown key
    with pytest.raises(ConfigError, match=r"filter\.rate_hz: unknown key"):
        resolve_filter(write(tmp_path, "[filter]\nrate_hz = 7.0\n"))


def test_ros2_is_off_by_default_and_its_namespace_is_the_vehicle() -> None:
    config = load_config()
    assert not config.ros2.enabled
    assert (config.ros2.domain_id, config.ros2.namespace, config.ros2.node_name) == (
        0,
        "/demo",
        "navkf",
    )
    assert (config.ros2.frame_id, config.ros2.child_frame_id) == ("map", "base_link")
    on = load_config(None, Overrides(vehicle="rover_2", ros2=True))
    assert on.ros2.enabled
    assert on.ros2.namespace == "/rover_2"
    assert on.table["ros2"]["namespace"] == "/rover_2"


def test_ros2_keys_are_checked_as_ros_2_names(tmp_path: Path) -> None:
    path = write(tmp_path, "[ros2]\ndomain_id = 233\ncolour = 1\n")
    assert sorted(p.split(": ", 1)[1] for p in problems_of(path)) == [
        "ros2.colour: unknown key (known: child_frame_id, domain_id, enabled, frame_id, "
        "namespace, node_name)",
        "ros2.domain_id: must be an integer >= 0 and <= 232, got 233",
    ]
    path = write(
        tmp_path,
        '[ros2]\nenabled = true\ndomain_id = 232\nnamespace = "robots/"\n'
        'node_name = "nav-kf"\nframe_id = ""\nchild_frame_id = "base link"\n',
    )
    problems = [p.split(": ", 1)[1] for p in problems_of(path)]
    assert len(problems) == 4, problems  # every one at once
    assert problems[0].startswith("ros2.namespace: 'robots/' is not a ROS 2 namespace")
    assert problems[1].startswith("ros2.node_name: 'nav-kf' is not a ROS 2 name")
    assert problems[2] == "ros2.frame_id: '': a frame id is a non-empty word"
    assert problems[3] == "ros2.child_frame_id: 'base link': a frame id is a non-empty word"


def test_a_vehicle_name_that_is_no_ros_2_name_needs_a_namespace_only_when_enabled(
    tmp_path: Path,
) -> None:
    load_config(None, Overrides(vehicle="rover-7"))  # [ros2] off: nothing to say
    (problem,) = problems_of(None, Overrides(vehicle="rover-7", ros2=True))
    assert problem.startswith("ros2.namespace: '/rover-7' is not a ROS 2 namespace")
    assert "set [ros2] namespace" in problem
    path = write(tmp_path, '[ros2]\nnamespace = "/fleet/rover7"\n')
    config = load_config(path, Overrides(vehicle="rover-7", ros2=True))
    assert config.ros2.namespace == "/fleet/rover7"


@pytest.mark.parametrize(
    "section", ["vehicle", "sources", "filter", "zenoh", "log", "bus", "foxglove", "ros2"]
)
@pytest.mark.parametrize("value", ["1", '"x"', "[1, 2]"])
def test_a_section_that_is_not_a_table_is_one_problem_naming_it(
    tmp_path: Path, section: str, value: str
) -> None:
    """`zenoh = 1` was a TypeError traceback (the [zenoh] keys set explicitly were looked up in
    the value before its type was checked)."""
    path = tmp_path / "navkf.toml"
    path.write_text(f"{section} = {value}\n", "utf-8")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    kind = type(tomllib.loads(f"v = {value}")["v"]).__name__
    assert str(info.value) == f"{path}: {section}: expected a table [{section}], got {kind}"
