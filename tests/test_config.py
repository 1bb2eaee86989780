"""Campaign configs: shipped examples are valid, every class of bad input names its key path,
``check`` and ``schema`` behave as a user expects."""

from __future__ import annotations

import copy
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from builders import ROOT

from acquisition.config import (
    BistaticCampaign,
    MonostaticCampaign,
    json_schema,
    load_config,
    parse_config,
)
from acquisition.plan_summary import summarize
from instruments.validation import ConfigError

CONFIGS = sorted((ROOT / "configs").glob("*.yaml"))
CORRIDOR = ROOT / "configs" / "corridor_dry_run.yaml"
HALL = ROOT / "configs" / "hall_slam_dry_run.yaml"


def corridor() -> dict:
    return yaml.safe_load(CORRIDOR.read_text())


def hall() -> dict:
    return yaml.safe_load(HALL.read_text())


def problems_of(data: dict) -> list[str]:
    with pytest.raises(ConfigError) as err:
        parse_config(data, "bad.yaml")
    return [p.render() for p in err.value.problems]


@pytest.mark.parametrize("path", CONFIGS, ids=[p.name for p in CONFIGS])
def test_shipped_configs_are_valid(path: Path) -> None:
    campaign = load_config(path)
    assert campaign.kind in ("monostatic", "bistatic_ssb")


def test_kinds_select_models() -> None:
    assert isinstance(load_config(CORRIDOR), MonostaticCampaign)
    assert isinstance(load_config(HALL), BistaticCampaign)


def test_defaults_are_the_papers_values() -> None:
    c = load_config(CORRIDOR)
    assert (c.processing.range_cells, c.processing.angle_cells) == (391, 221)
    assert c.processing.ista_lambda == 0.08
    assert c.processing.min_separation_m == 2.3 and c.processing.min_separation_deg == 20.0
    b = load_config(HALL)
    assert b.processing.p_detect == 0.95 and b.processing.p_survive == 0.999
    assert b.instruments.bs_array.spacing_wl == 0.588


def _set_at(data: dict, key: str, value: object) -> None:
    """Set the value at a problem's key path (``plan.ue_tracks[0].name``) in ``data``."""
    *parents, leaf = re.findall(r"\w+", key)
    for part in parents:
        data = data[int(part)] if part.isdigit() else data[part]
    data[leaf] = copy.deepcopy(value)  # a fresh value in each document, as a literal gives


def _bad_at(what: str, key: str, value: object, words: str) -> tuple:
    """A BAD_INPUTS row that sets ``value`` at ``key``, the key path the problem must name."""
    return (what, lambda d: _set_at(d, key, value), key, words)


BAD_INPUTS = [
    # (what, mutate, expected key path, expected words)
    _bad_at("unknown top-level key", "scan_speed", 3, "unknown key"),
    _bad_at("unknown nested key", "plan.scan.stpe_deg", 1, "unknown key"),
    _bad_at("wrong type", "waveform.n_symbols", "many", "integer"),
    _bad_at("negative bandwidth", "waveform.bandwidth_hz", -400e6, "greater than 0"),
    _bad_at("scan step of 0", "plan.scan.step_deg", 0, ""),
    _bad_at(
        "scan step that does not divide the sector", "plan.scan.step_deg", 3.0, "does not divide"
    ),
    _bad_at("FFT smaller than the active subcarriers", "waveform.fft_size", 2048, "n_active"),
    _bad_at("FFT size not a power of two", "waveform.fft_size", 4000, "power of two"),
    _bad_at(
        "max power above the hardware limit",
        "instruments.lo_tx.max_power_dbm",
        35.0,
        "hardware limit",
    ),
    _bad_at(
        "power above the configured maximum", "instruments.lo_rx.power_dbm", 17.0, "max_power_dbm"
    ),
    _bad_at(
        "VST power above its hardware limit",
        "instruments.vst.max_power_dbm",
        25.0,
        "hardware limit",
    ),
    _bad_at(
        "LO that does not reach the carrier", "instruments.lo_rx.frequency_hz", 24.0e9, "carrier"
    ),
    _bad_at("unknown rotator driver", "instruments.rotator_tx.driver", "spid", "gs232b"),
    _bad_at("inverted rotator limits", "instruments.rotator_rx.limits_deg", [90, -90], "min < max"),
    (
        "missing required key",
        lambda d: d["instruments"].pop("lo_tx"),
        "instruments.lo_tx",
        "missing",
    ),
    _bad_at("unknown kind", "kind", "sonar", "must be one of"),
]


@pytest.mark.parametrize(
    ("what", "mutate", "path", "words"), BAD_INPUTS, ids=[b[0] for b in BAD_INPUTS]
)
def test_bad_input_names_key_path(what, mutate, path, words) -> None:
    data = corridor()
    mutate(data)
    problems = problems_of(data)
    matching = [p for p in problems if p.startswith(path + ":")]
    assert matching, f"{what}: no problem names {path!r}: {problems}"
    assert words in matching[0], matching[0]


def test_bad_values_are_quoted() -> None:
    data = corridor()
    data["waveform"]["bandwidth_hz"] = -400e6
    (problem,) = problems_of(data)
    assert "-400000000.0" in problem


def test_every_problem_reported_at_once_with_file_name() -> None:
    data = corridor()
    data["waveform"]["bandwidth_hz"] = -1
    data["plan"]["scan"]["step_deg"] = 0
    data["instruments"]["lo_tx"]["max_power_dbm"] = 99
    with pytest.raises(ConfigError) as err:
        parse_config(data, "lab.yaml")
    paths = {p.path for p in err.value.problems}
    assert {
        "waveform.bandwidth_hz",
        "plan.scan.step_deg",
        "instruments.lo_tx.max_power_dbm",
    } <= paths
    assert all(line.strip().startswith("lab.yaml") for line in str(err.value).splitlines())


def test_bistatic_bad_inputs() -> None:
    data = hall()
    data["instruments"]["bs_array"]["active"] = 9
    data["instruments"]["ue_array"]["gpio"]["latch"] = 0  # collides with beam bit 0
    data["waveform"]["fft_size"] = 128
    data["plan"]["ue_tracks"][0]["points_m"] = [[1.0, 1.0]]
    problems = problems_of(data)
    for path in (
        "instruments.bs_array",
        "instruments.ue_array.gpio",
        "waveform.fft_size",
        "plan.ue_tracks[0].points_m",
    ):
        assert any(p.startswith(path + ":") for p in problems), (path, problems)


def test_invalid_yaml_names_line(tmp_path: Path) -> None:
    bad = tmp_path / "broken.yaml"
    bad.write_text("kind: monostatic\nplan: [unclosed\n")
    with pytest.raises(ConfigError) as err:
        load_config(bad)
    assert str(bad) in str(err.value) and "line" in str(err.value)


def test_empty_and_missing_files(tmp_path: Path) -> None:
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    with pytest.raises(ConfigError, match="expected a mapping"):
        load_config(empty)
    with pytest.raises(ConfigError, match="file not found"):
        load_config(tmp_path / "nope.yaml")


def test_json_schema_covers_both_kinds_and_forbids_unknown_keys() -> None:
    schema = json_schema()
    text = json.dumps(schema)
    assert '"monostatic"' in text and '"bistatic_ssb"' in text
    defs = schema["$defs"]
    assert defs["ScanSector"]["additionalProperties"] is False
    assert defs["ScanSector"]["properties"]["step_deg"]["exclusiveMinimum"] == 0.0


def test_monostatic_plan_counts() -> None:
    c = load_config(CORRIDOR)
    s = summarize(c)
    assert s.locations == 11 and s.directions_per_location == 21
    assert s.captures == 11 * 21
    # 28 symbols at 120 kHz / FFT 4096: one long CP (288 + 256 samples) at the 0.5 ms boundary,
    # 27 normal CPs of 144*64*2^-3 Tc = 288 samples (4 Tc per sample at 491.52 MS/s).
    assert s.samples_per_capture == 27 * (4096 + 288) + (4096 + 544)
    assert s.bytes_on_disk == s.captures * s.samples_per_capture * 4
    assert s.capture_duration_s == pytest.approx(0.25e-3, rel=0.01)  # "about 0.25 ms" [V-B]


def test_bistatic_plan_counts() -> None:
    c = load_config(HALL)
    s = summarize(c)
    # 10 points; Table I rows for points 1-25 give four orientation pairs at each point
    assert s.locations == 10 and s.captures == 40
    assert s.directions_per_location == 64
    assert s.samples_per_capture == 1_228_800  # one 10 ms frame at 122.88 MS/s


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "run_campaign.py"), *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )


def test_cli_check_valid_config_and_figure(tmp_path: Path) -> None:
    fig = tmp_path / "plan.png"
    r = run_cli("check", str(CORRIDOR), "--figure", str(fig))
    assert r.returncode == 0, r.stderr
    assert "231" in r.stdout and "captures" in r.stdout
    assert "keysight_mxg" in r.stdout
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and fig.stat().st_size > 10_000


def test_cli_check_rejects_bad_config(tmp_path: Path) -> None:
    data = corridor()
    data["plan"]["scan"]["step_deg"] = 0
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(data))
    r = run_cli("check", str(bad))
    assert r.returncode == 2
    assert "plan.scan.step_deg" in r.stderr and str(bad) in r.stderr
    assert "Traceback" not in r.stderr


def test_cli_check_rejects_location_outside_scenario(tmp_path: Path) -> None:
    data = copy.deepcopy(corridor())
    data["plan"]["locations"] = [[26.0, 1.0], [80.0, 1.0]]
    bad = tmp_path / "outside.yaml"
    bad.write_text(yaml.safe_dump(data))
    r = run_cli("check", str(bad))
    assert r.returncode == 2 and "plan.locations[1]" in r.stderr


def test_cli_check_unknown_scenario(tmp_path: Path) -> None:
    data = corridor()
    data["scenario"] = "atlantis"
    bad = tmp_path / "nosuch.yaml"
    bad.write_text(yaml.safe_dump(data))
    r = run_cli("check", str(bad))
    assert r.returncode == 2 and "atlantis" in r.stderr and "Traceback" not in r.stderr


def test_cli_schema_is_json() -> None:
    r = run_cli("schema")
    assert r.returncode == 0
    assert json.loads(r.stdout)["title"] == "mmsense campaign config"


# ----------------------------------------------------------------------------- issue 13: bad input
# Every case a mutation fuzzer found: exit 2 from ``check``, one line per problem naming the
# file, the key path and what was expected, the value shortened; never a traceback.


def check_in_process(path: Path) -> tuple[int, str, str]:
    import contextlib
    import io

    import run_campaign

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = run_campaign.main(["check", str(path)])
    return code, out.getvalue(), err.getvalue()


def _mono(mutate) -> dict:
    data = corridor()
    mutate(data)
    return data


def _bi(mutate) -> dict:
    data = hall()
    mutate(data)
    return data


def _fault(**spec) -> dict:
    return _mono(lambda d: d["simulation"].update(inject_faults=[spec]))


def _refused_at(what: str, base, key: str, value: object, words: str) -> tuple:
    """A REFUSED row whose document (``base``: _mono or _bi) has ``value`` at ``key``, the
    key path the problem must name."""
    return (what, base(lambda d: _set_at(d, key, value)), key, words)


CORRIDOR_TEXT = CORRIDOR.read_text()
ALIAS_BOMB = "a: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"{chr(98 + i)}: &{chr(98 + i)} [{', '.join(['*' + chr(97 + i)] * 9)}]\n" for i in range(9)
)

REFUSED = [
    # (what, document or YAML text, key path, words in the message)
    _refused_at("settle_s .inf", _mono, "instruments.rotator_tx.settle_s", float("inf"), "finite"),
    _refused_at("relocation_s .inf", _mono, "plan.relocation_s", float("inf"), "finite"),
    _refused_at("n_symbols 1e9", _mono, "waveform.n_symbols", 10**9, "less than or equal to 11200"),
    _refused_at("count 1e9", _mono, "plan.locations.count", 10**9, "less than or equal to 10000"),
    _refused_at("step_deg 1e-9", _mono, "plan.scan.step_deg", 1e-9, "at most 3601"),
    _refused_at("5000-character name", _mono, "name", "x" * 5000, "at most 64"),
    _refused_at("NUL in a name", _mono, "name", "a\x00b", "U+0000"),
    ("alias bomb", ALIAS_BOMB, None, "more than 50000 values"),  # at the key the walk reached
    ("20 000 nested lists", "plan: " + "[" * 20_000 + "]" * 20_000 + "\n", "", "nesting depth"),
    (
        "100 nested mappings",
        "plan:\n" + "".join(f"{' ' * i}k:\n" for i in range(1, 100)),
        "",
        "nested deeper",
    ),
    _refused_at(
        "UE track ../../evil", _bi, "plan.ue_tracks[0].name", "../../evil", "letters, digits"
    ),
    _refused_at("UE track 'a b'", _bi, "plan.ue_tracks[0].name", "a b", "letters, digits"),
    _refused_at("campaign name as a path", _mono, "name", "../runs", "letters, digits"),
    _refused_at("true as metres", _mono, "antenna_separation_m", True, "not true/false"),
    _refused_at(
        "true as deg/s", _mono, "instruments.rotator_tx.slew_deg_s", True, "not true/false"
    ),
    _refused_at("true in a point", _mono, "plan.locations.start_m", [True, 1.0], "not true/false"),
    (
        "!!binary name",
        CORRIDOR_TEXT.replace("name: corridor-dry-run", "name: !!binary aGVsbG8="),
        "",
        "tag 'tag:yaml.org,2002:binary' is not allowed",
    ),
    _refused_at(
        "slew_deg_s .inf", _mono, "instruments.rotator_tx.slew_deg_s", float("inf"), "finite"
    ),
    _refused_at(
        "slew_deg_s 1e-300",
        _mono,
        "instruments.rotator_tx.slew_deg_s",
        1e-300,
        "greater than or equal to 0.1",
    ),
    _refused_at("baudrate 1e20", _mono, "instruments.rotator_tx.baudrate", 10**20, "64 bits"),
    _refused_at(
        "baudrate 12345",
        _mono,
        "instruments.rotator_tx.baudrate",
        12345,
        "standard serial baud rate",
    ),
    _refused_at(
        "rotator timeout .inf", _mono, "instruments.rotator_tx.timeout_s", float("inf"), "finite"
    ),
    _refused_at("fft_size 2^40", _mono, "waveform.fft_size", 2**40, "less than or equal to 65536"),
    _refused_at("max_range_m .inf", _mono, "processing.max_range_m", float("inf"), "finite"),
    _refused_at(
        "max_range_m beyond the unambiguous range",
        _mono,
        "processing.max_range_m",
        5000.0,
        "unambiguous range",
    ),
    (
        "model priors [2, -1]",
        _mono(lambda d: d["processing"].update(model_priors=[2, -1])),
        "processing.model_priors[0]",
        "less than or equal to 1",
    ),
    (
        "model priors [nan, nan]",
        _mono(lambda d: d["processing"].update(model_priors=[float("nan")] * 2)),
        "processing.model_priors[0]",
        "finite",
    ),
    _refused_at(
        "model priors that do not sum to 1",
        _mono,
        "processing.model_priors",
        [0.5, 0.2],
        "sum to 0.7",
    ),
    (
        "unknown fault",
        _fault(instrument="lo_tx", fault="explode"),
        "simulation.inject_faults[0].fault",
        "no_reply",
    ),
    (
        "unknown fault role",
        _fault(instrument="toaster", fault="no_reply"),
        "simulation.inject_faults[0].instrument",
        "rotator_tx",
    ),
    (
        "at_capture beyond the plan",
        _fault(instrument="lo_tx", fault="no_reply", at_capture=5000),
        "simulation.inject_faults[0].at_capture",
        "0..230",
    ),
    (
        "stuck_bit without its register",
        _bi(
            lambda d: d.setdefault("simulation", {}).update(
                inject_faults=[{"instrument": "bs_array", "fault": "stuck_bit"}]
            )
        ),
        "simulation.inject_faults[0].fault",
        "needs register and bit",
    ),
    _refused_at(
        "bistatic bridge without a serial",
        _bi,
        "instruments.bs_array.bridge",
        "ftdi://ftdi:232h/1",
        "names no serial",
    ),
    _refused_at(
        "two arrays on one bridge",
        _bi,
        "instruments.ue_array.bridge",
        "ftdi://ftdi:232h:BS0001/1",
        "same device",
    ),
    _refused_at(
        "bridge that is not a pyftdi URL",
        _bi,
        "instruments.ue_array.bridge",
        "/dev/ttyUSB3",
        "pyftdi URL",
    ),
    _refused_at(
        "bs_agent not an endpoint",
        _bi,
        "instruments.bs_agent",
        "not an endpoint",
        "tcp://HOST:PORT",
    ),
    _refused_at(
        "bs_agent port out of range",
        _bi,
        "instruments.bs_agent",
        "tcp://127.0.0.1:99999",
        "ZMQ endpoint",
    ),
    ("duplicate key", CORRIDOR_TEXT + "name: again\n", "", "duplicate key 'name'"),
    _refused_at(
        "VISA resource that is not one",
        _mono,
        "instruments.lo_tx.resource",
        "not a visa string",
        "not a VISA resource string",
    ),
    (
        "VISA socket port out of range",
        _mono(
            lambda d: d["instruments"]["lo_rx"].update(resource="TCPIP::10.0.0.1::99999::SOCKET")
        ),
        "instruments.lo_rx.resource",
        "TCP port",
    ),
    _refused_at(
        "UHD args that are not key=value",
        _bi,
        "instruments.bs_usrp.args",
        "x300 please",
        "key=value",
    ),
    _refused_at("bad plan.locations line", _mono, "plan.locations.count", "many", "valid integer"),
    _refused_at(
        "plan.locations neither a line nor a list",
        _mono,
        "plan.locations",
        "here",
        "a line {start_m, step_m, count} or a list of [x, y]",
    ),
    (
        "a location outside the scenario",
        _mono(lambda d: d["plan"].update(locations=[[26.0, 1.0], [80.0, 1.0]])),
        "plan.locations[1]",
        "outside the scenario",
    ),
    _refused_at(
        "I/Q rate above the radio's",
        _bi,
        "waveform.fft_size",
        2048,
        "245.76 MS/s, above the 200 MS/s",
    ),
    (
        "a chart too big to hold",
        _mono(lambda d: d["processing"].update(range_cells=5000, angle_cells=5000)),
        "processing.range_cells",
        "chart cells",
    ),
    _refused_at(
        "a GS-232B mount offset the protocol cannot command",
        _mono,
        "instruments.rotator_rx.mount_offset_deg",
        -180.0,
        "equivalent offset in that range (e.g. 180)",
    ),
    (
        "a TX power the BS DAC clips at the configured gain",
        _bi(lambda d: d["instruments"]["bs_usrp"].update(tx_gain_db=1e-6)),
        "waveform.tx_power_dbm",
        "would clip the BS DAC",
    ),
    _refused_at("an unhashable kind", _mono, "kind", ["monostatic"], "must be one of"),
]


@pytest.mark.parametrize(
    ("what", "document", "path", "words"), REFUSED, ids=[r[0] for r in REFUSED]
)
def test_check_refuses_bad_input_naming_file_and_key(
    tmp_path: Path, what, document, path, words
) -> None:
    config = tmp_path / "bad.yaml"
    if isinstance(document, str):
        config.write_text(document)
    else:
        config.write_text(yaml.safe_dump(document))
    code, _, err = check_in_process(config)
    assert code == 2, (what, err)
    lines = err.splitlines()
    assert lines[0].startswith(f"{config}: ") and "problem(s)" in lines[0], err
    if path is None:  # any key path
        where = f"  {config}: "
    else:
        where = f"  {config}: {path}" if path else f"  {config}: (document): "
    matching = [line for line in lines[1:] if line.startswith(where)]
    assert matching, f"{what}: no problem at {path!r}: {err}"
    assert any(words in line for line in matching), (what, matching)
    assert len(err) < 5000, f"{what}: a {len(err)}-character message"


def test_quoted_values_are_shortened(tmp_path: Path) -> None:
    config = tmp_path / "long.yaml"
    config.write_text(yaml.safe_dump(_mono(lambda d: d.update(name="x" * 5000))))
    code, _, err = check_in_process(config)
    (line,) = [x for x in err.splitlines() if ": name: " in x]
    assert code == 2 and "(got 'xxx" in line and "..." in line and len(line) < 400


@pytest.mark.parametrize("target", ["/dev/zero", "/", "/nonexistent.yaml"])
def test_check_refuses_what_is_not_a_regular_file(target: str) -> None:
    code, _, err = check_in_process(Path(target))
    assert code == 2 and err.startswith(f"{target}: ")


def test_file_above_the_size_cap_is_refused_unread(tmp_path: Path) -> None:
    from instruments.validation import MAX_DOCUMENT_BYTES

    big = tmp_path / "big.yaml"
    big.write_text(CORRIDOR_TEXT + "#" * MAX_DOCUMENT_BYTES)
    with pytest.raises(ConfigError, match=f"larger than {MAX_DOCUMENT_BYTES} bytes"):
        load_config(big)


def test_self_referencing_alias_is_a_depth_problem(tmp_path: Path) -> None:
    loop = tmp_path / "loop.yaml"
    loop.write_text(CORRIDOR_TEXT + "looped: &d [*d]\n")
    with pytest.raises(ConfigError, match="nested deeper than 32 levels"):
        load_config(loop)


def test_integers_beyond_64_bits_and_non_text_keys_are_refused(tmp_path: Path) -> None:
    bad = tmp_path / "keys.yaml"
    bad.write_text(CORRIDOR_TEXT + "1: numeric\n")
    with pytest.raises(ConfigError, match="is not text"):
        load_config(bad)
    data = corridor()
    data["waveform"]["seed"] = 2**64
    assert any("64 bits" in p for p in problems_of(data))


def test_scenario_errors_name_the_config_and_its_scenario_key(tmp_path: Path) -> None:
    scenario = tmp_path / "room.yaml"
    scenario.write_text(
        "name: room\nwalls:\n  - {a: [0, 0], b: [10, 0], material: unobtainium}\n"
        "  - {a: [0, 0], b: [0, 10], material: drywall}\n"
    )
    config = tmp_path / "cfg.yaml"
    config.write_text(yaml.safe_dump(_mono(lambda d: d.update(scenario="room.yaml"))))
    code, _, err = check_in_process(config)
    assert code == 2
    assert f"  {config}: scenario: {scenario}: walls[0].material: unknown material" in err


def test_scenario_symlink_loop_is_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / "a").symlink_to(tmp_path / "b")
    (tmp_path / "b").symlink_to(tmp_path / "a")
    config = tmp_path / "cfg.yaml"
    config.write_text(yaml.safe_dump(_mono(lambda d: d.update(scenario="a"))))
    code, _, err = check_in_process(config)
    assert code == 2 and f"{config}: scenario: cannot resolve the path" in err, err
    code, _, err = check_in_process(tmp_path / "a")
    assert code == 2 and "cannot read file" in err, err


def test_scenario_without_walls_is_refused_with_its_key(tmp_path: Path) -> None:
    (tmp_path / "void.yaml").write_text("name: void\nwalls: []\n")
    config = tmp_path / "cfg.yaml"
    config.write_text(yaml.safe_dump(_mono(lambda d: d.update(scenario="void.yaml"))))
    code, _, err = check_in_process(config)
    assert code == 2 and f"{config}: scenario: " in err and "walls: expected at least one" in err


def test_scenario_name_limits(tmp_path: Path) -> None:
    for name, words in (("x" * 5000, "at most 64"), ("a\x00b", "U+0000"), (" pad", "one line")):
        (tmp_path / "s.yaml").write_text(
            yaml.safe_dump(
                {"name": name, "walls": [{"a": [0, 0], "b": [50, 0], "material": "metal"}]}
            )
        )
        config = tmp_path / "cfg.yaml"
        config.write_text(yaml.safe_dump(_mono(lambda d: d.update(scenario="s.yaml"))))
        code, _, err = check_in_process(config)
        assert code == 2 and "scenario: " in err and words in err, err


def test_run_refuses_what_check_refuses_before_a_run_directory_exists(tmp_path: Path) -> None:
    from acquisition import session

    bad = tmp_path / "outside.yaml"
    bad.write_text(yaml.safe_dump(_mono(lambda d: d["plan"].update(locations=[[80.0, 1.0]]))))
    for dry in (True, False):
        out = tmp_path / f"run-{dry}"
        with pytest.raises(ConfigError) as err:
            session.start(bad, out, dry=dry, live=False)
        assert "plan.locations[0]" in str(err.value) and not out.exists()
    # the plan check too: a scan direction the rotator's limits cannot reach
    limits = tmp_path / "limits.yaml"
    limits.write_text(
        yaml.safe_dump(_mono(lambda d: d["instruments"]["rotator_rx"].update(limits_deg=[90, 200])))
    )
    with pytest.raises(ConfigError, match=r"instruments\.rotator_rx\.limits_deg"):
        session.start(limits, tmp_path / "run-limits", dry=True, live=False)


def test_cli_dry_run_exits_2_on_a_fault_spec_check_refuses(tmp_path: Path) -> None:
    bad = tmp_path / "fault.yaml"
    bad.write_text(yaml.safe_dump(_fault(instrument="lo_tx", fault="explode")))
    r = run_cli("dry-run", str(bad), "--out", str(tmp_path / "run"), "--no-process")
    assert r.returncode == 2, r.stderr
    assert "simulation.inject_faults[0].fault" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "run").exists()


def test_cli_check_alias_bomb_and_dev_zero_exit_2_quickly(tmp_path: Path) -> None:
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text(ALIAS_BOMB)
    for target in (bomb, Path("/dev/zero")):
        r = run_cli("check", str(target))
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        assert r.stderr.startswith(f"{target}: ")


def test_limits_are_in_the_json_schema() -> None:
    defs = json_schema()["$defs"]
    assert defs["LocationLine"]["properties"]["count"]["maximum"] == 10_000
    assert defs["OfdmRadarWaveform"]["properties"]["fft_size"]["maximum"] == 2**16
    assert defs["RotatorConfig"]["properties"]["slew_deg_s"]["minimum"] == 0.1
