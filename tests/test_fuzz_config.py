"""Property-based fuzzing of ``run_campaign.py check`` with mutated shipped configs.

Every example takes one of ``configs/*.yaml`` (and, sometimes, the scenario it names), applies
one to four mutations, writes the result and runs ``check`` in-process. The properties:

* the exit status is 0 (valid) or 2 (bad input), never 1 and never an exception;
* a refusal is a message on stderr that starts with the file's name and names a key path
  (``FILE: N problem(s):`` then ``FILE: key.path: what was expected (got VALUE)``), and it is
  short whatever the input (values are shortened, at most 30 problems are listed);
* an accepted config's derived sizes (captures, samples per capture, bytes on disk, wall
  time) are within the limits of :mod:`acquisition.config`;
* each example finishes within :data:`EXAMPLE_TIMEOUT_S` (a hang detector, far above the
  0.1-1 s an example takes) and the whole run grows the process's peak memory by less than
  :data:`MAX_RSS_GROWTH_MB`.

Mutations act on the parsed document (a value replaced by one from a pool of hostile values or
drawn by hypothesis: huge/tiny/negative/non-finite numbers, booleans, long, NUL-containing or
path-like strings, bytes, deep nesting, big lists; keys deleted, added, renamed; lists emptied
or wrapped) and on the YAML text (alias bombs, self-referencing aliases, duplicate keys, tags,
deep flow nesting, truncation, byte flips, invalid UTF-8, a BOM, CRLF, tabs).

Hypothesis runs derandomised (a fixed seed per test, no example database), so CI is
deterministic. ``MMSENSE_FUZZ_EXAMPLES=5000`` runs more examples locally.
"""

from __future__ import annotations

import contextlib
import copy
import io
import math
import os
import re
import resource
import signal
import time
from pathlib import Path
from typing import Any
from unittest import mock

import pytest
import yaml
from builders import ROOT
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import run_campaign
from acquisition import config as cfg
from acquisition import preflight
from acquisition.plan_summary import summarize
from acquisition.preflight import Prepared, prepare
from instruments.validation import MAX_PROBLEMS_SHOWN, parse_yaml

CONFIGS = sorted((ROOT / "configs").glob("*.yaml"))
SCENARIOS = {p.stem: p for p in (ROOT / "sims" / "scenarios").glob("*.yaml")}
EXAMPLES = int(os.environ.get("MMSENSE_FUZZ_EXAMPLES", "150"))
EXAMPLE_TIMEOUT_S = 60
MAX_RSS_GROWTH_MB = 1024
#: a refusal lists at most 30 problems, each a line of bounded length
MAX_STDERR_CHARS = 40_000

HOSTILE: list[Any] = [
    0,
    -1,
    1,
    2,
    255,
    256,
    65535,
    2**31,
    2**53 + 1,
    2**63,
    2**64,
    10**20,
    10**400,
    1e9,
    1e-9,
    -1e-300,
    5e-324,
    1e308,
    math.inf,
    -math.inf,
    math.nan,
    0.5,
    -0.0,
    True,
    False,
    None,
    "",
    " ",
    "x" * 5000,
    "a\x00b",
    "a\x1bb",
    "../../evil",
    "/etc/passwd",
    "a b",
    "\u202etxt",
    "\U0001f600",
    "1e9",
    ".inf",
    "nan",
    "yes",
    "tcp://",
    "tcp://host:0",
    "tcp://127.0.0.1:99999",
    "ftdi://ftdi:232h/9",
    "ftdi://ftdi:232h:X/1",
    "TCPIP::host::5025::SOCKET",
    "TCPIP::host::0::SOCKET",
    "GPIB0::1::INSTR",
    "not an endpoint",
    "socket://127.0.0.1:1",
    "no_reply",
    "stuck_bit",
    "lo_tx",
    "bs_array",
    b"\x00\xff",
    [],
    {},
    [1, 2],
    [1.0, 2.0, 3.0],
    [True, False],
    [[1, 2]] * 3,
    [[0.0, 0.0], [1e9, 1e9]],
    {"start_m": [0, 0], "step_m": [0, 0], "count": 10**6},
    {"unknown": 1},
    {"instrument": "lo_tx", "fault": "no_reply", "at_capture": 10**6},
    {"instrument": "bs_array", "fault": "stuck_bit"},
    list(range(20_000)),
]

UNKNOWN_KEYS = ["extra", "nmae", "kind", "name", "plan", "points_m", "<<", "", "x" * 300]


# ----------------------------------------------------------------------------- documents


def _nodes(doc: Any) -> list[tuple[Any, ...]]:
    """Paths to every value of a document (mapping keys and list indices)."""
    out: list[tuple[Any, ...]] = []
    stack: list[tuple[Any, tuple[Any, ...]]] = [(doc, ())]
    while stack:
        value, path = stack.pop()
        out.append(path)
        if isinstance(value, dict):
            stack.extend((v, (*path, k)) for k, v in value.items())
        elif isinstance(value, list):
            stack.extend((v, (*path, i)) for i, v in enumerate(value))
    return sorted(out, key=repr)


def _get(doc: Any, path: tuple[Any, ...]) -> Any:
    for p in path:
        doc = doc[p]
    return doc


def _set(doc: Any, path: tuple[Any, ...], value: Any) -> Any:
    if not path:
        return value
    _get(doc, path[:-1])[path[-1]] = value
    return doc


def _deep(depth: int) -> Any:
    value: Any = 1
    for _ in range(depth):
        value = [value]
    return value


def _scale(value: Any, exponent: int, negate: bool) -> Any:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return value
    out = value * 10.0**exponent if isinstance(value, float) else value * 10 ** max(exponent, 0)
    return -out if negate else out


# a mutation is (name, index, parameter); index picks the node, modulo the node count
tree_mutation = st.one_of(
    st.tuples(st.just("hostile"), st.integers(0, 10**6), st.sampled_from(range(len(HOSTILE)))),
    st.tuples(st.just("float"), st.integers(0, 10**6), st.floats(allow_nan=True)),
    st.tuples(st.just("int"), st.integers(0, 10**6), st.integers(-(2**70), 2**70)),
    st.tuples(st.just("text"), st.integers(0, 10**6), st.text(max_size=40)),
    st.tuples(
        st.just("scale"),
        st.integers(0, 10**6),
        st.tuples(st.integers(-15, 15), st.booleans()),
    ),
    st.tuples(st.just("delete"), st.integers(0, 10**6), st.none()),
    st.tuples(st.just("add_key"), st.integers(0, 10**6), st.sampled_from(UNKNOWN_KEYS)),
    st.tuples(st.just("stringify"), st.integers(0, 10**6), st.none()),
    st.tuples(st.just("wrap"), st.integers(0, 10**6), st.none()),
    st.tuples(st.just("deep"), st.integers(0, 10**6), st.integers(1, 200)),
    st.tuples(st.just("repeat"), st.integers(0, 10**6), st.integers(2, 3000)),
)

ALIAS_BOMB = "bomb_a: &a [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"bomb_{chr(98 + i)}: &{chr(98 + i)} [{', '.join(['*' + chr(97 + i)] * 10)}]\n"
    for i in range(8)
)
TEXT_SNIPPETS = [
    ALIAS_BOMB,
    "loop: &l [*l]\n",
    "self: &m {k: *m}\n",
    "name: again\n",
    "kind: monostatic\n",
    "name: !!binary aGVsbG8=\n",
    "x: !!python/object:os.system ls\n",
    "x: !!set {a, b}\n",
    "x: !!timestamp 2001-12-14\n",
    "x: !custom 1\n",
    "x: " + "[" * 20_000 + "]" * 20_000 + "\n",
    "x: " + "{a: " * 500 + "1" + "}" * 500 + "\n",
    "x: *undefined\n",
    "? [a, b]\n: 1\n",
    "1: numeric key\n",
    "---\nsecond: document\n",
    "x: 1e400\n",
    "x: 0x" + "f" * 200 + "\n",
    "x: " + "9" * 5000 + "\n",
    "%YAML 9.9\n---\n",
    "\t- tab\n",
    "<<: {kind: bistatic_ssb}\n",
]

text_mutation = st.one_of(
    st.tuples(st.just("insert"), st.integers(0, 10**6), st.sampled_from(range(len(TEXT_SNIPPETS)))),
    st.tuples(st.just("truncate"), st.integers(0, 10**6), st.none()),
    st.tuples(st.just("flip"), st.integers(0, 10**6), st.integers(0, 255)),
    st.tuples(st.just("bytes"), st.integers(0, 10**6), st.binary(min_size=1, max_size=8)),
    st.tuples(st.just("crlf"), st.just(0), st.none()),
    st.tuples(st.just("bom"), st.just(0), st.none()),
    st.tuples(st.just("tabs"), st.just(0), st.none()),
)


def _mutate_tree(doc: Any, mutation: tuple[str, int, Any]) -> Any:
    name, index, param = mutation
    paths = _nodes(doc)
    path = paths[index % len(paths)]
    here = _get(doc, path)
    if name == "hostile":
        return _set(doc, path, copy.deepcopy(HOSTILE[param]))
    if name in ("float", "int", "text"):
        return _set(doc, path, param)
    if name == "scale":
        return _set(doc, path, _scale(here, *param))
    if name == "delete" and path:
        del _get(doc, path[:-1])[path[-1]]
        return doc
    if name == "add_key" and isinstance(here, dict):
        here[param] = HOSTILE[index % len(HOSTILE)]
        return doc
    if name == "stringify":
        return _set(doc, path, str(here))
    if name == "wrap":
        return _set(doc, path, [here])
    if name == "deep":
        return _set(doc, path, _deep(param))
    if name == "repeat" and isinstance(here, list) and here:
        return _set(doc, path, (here * param)[: max(param, len(here))])
    return doc


def _mutate_text(raw: bytes, mutation: tuple[str, int, Any]) -> bytes:
    name, index, param = mutation
    at = index % (len(raw) + 1)
    if name == "insert":
        snippet = TEXT_SNIPPETS[param].encode()
        line_start = raw.rfind(b"\n", 0, at) + 1  # at the start of a line: a top-level key
        return raw[:line_start] + snippet + raw[line_start:]
    if name == "truncate":
        return raw[:at]
    if name == "flip" and raw:
        i = index % len(raw)
        return raw[:i] + bytes([raw[i] ^ (param or 1)]) + raw[i + 1 :]
    if name == "bytes":
        return raw[:at] + param + raw[at:]
    if name == "crlf":
        return raw.replace(b"\n", b"\r\n")
    if name == "bom":
        return b"\xef\xbb\xbf" + raw
    if name == "tabs":
        return raw.replace(b"  ", b"\t")
    return raw


def _dump(doc: Any) -> bytes:
    try:
        text = yaml.safe_dump(doc, allow_unicode=True, sort_keys=False, width=4096)
    except (yaml.YAMLError, RecursionError, ValueError):
        text = repr(doc)  # not representable: the loader sees whatever this is
    return text.encode("utf-8", errors="surrogatepass")


# ----------------------------------------------------------------------------- the property


class _Hang(Exception):
    pass


def _alarm(signum: int, frame: Any) -> None:
    raise _Hang(f"check took more than {EXAMPLE_TIMEOUT_S} s")


def run_check(path: Path) -> tuple[int, str, str, Prepared | None]:
    """``run_campaign.py check PATH`` in-process: (exit status, stdout, stderr, and what
    :func:`acquisition.preflight.prepare` returned to check, if it returned)."""
    out, err = io.StringIO(), io.StringIO()
    seen: list[Prepared] = []

    def spy(config_path: str | Path) -> Prepared:
        seen.append(prepare(config_path))
        return seen[-1]

    # a per-example alarm that keeps (and then restores) pytest-timeout's own timer
    old = signal.signal(signal.SIGALRM, _alarm)
    outer_s, outer_interval_s = signal.setitimer(signal.ITIMER_REAL, EXAMPLE_TIMEOUT_S)
    started = time.monotonic()
    try:
        with (
            mock.patch.object(preflight, "prepare", spy),
            contextlib.redirect_stdout(out),
            contextlib.redirect_stderr(err),
        ):
            code = run_campaign.main(["check", str(path)])
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
        if outer_s:
            left_s = max(outer_s - (time.monotonic() - started), 1e-3)
            signal.setitimer(signal.ITIMER_REAL, left_s, outer_interval_s)
    return code, out.getvalue(), err.getvalue(), (seen[-1] if seen else None)


_PROBLEM_LINE = re.compile(r"^  (\S.*?): ((\S.*?): .+|\(and \d+ more problems\))$")


def assert_clean_outcome(
    path: Path, code: int, stdout: str, stderr: str, prepared: Prepared | None
) -> None:
    assert code in (0, 2), (code, stderr[-2000:])
    assert "Traceback" not in stderr
    if code == 2:
        lines = stderr.splitlines()
        assert lines and lines[0].startswith(f"{path}: "), stderr[:2000]
        assert re.match(r"^.+: \d+ problem\(s\):$", lines[0]), lines[0]
        body = lines[1:]
        assert body and all(_PROBLEM_LINE.match(x) for x in body), stderr[:2000]
        assert len(body) <= MAX_PROBLEMS_SHOWN + 1
        assert len(stderr) < MAX_STDERR_CHARS
        return
    assert "config valid" in stdout
    assert prepared is not None
    s = summarize(prepared.campaign, prepared.plan)
    assert 1 <= s.captures <= cfg.MAX_CAPTURES
    assert 1 <= s.samples_per_capture <= cfg.MAX_SAMPLES_PER_CAPTURE
    assert s.bytes_on_disk <= cfg.MAX_BYTES_ON_DISK
    assert s.locations <= max(cfg.MAX_LOCATIONS, cfg.MAX_UE_TRACKS * cfg.MAX_TRACK_POINTS)
    assert math.isfinite(s.wall_time_s) and s.wall_time_s >= 0.0
    assert len(prepared.campaign.name) <= cfg.MAX_NAME_CHARS


@pytest.fixture(scope="module")
def rss_guard():
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    yield
    grown_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
    assert grown_mb < MAX_RSS_GROWTH_MB, f"peak memory grew by {grown_mb:.0f} MB"


FUZZ = settings(
    max_examples=EXAMPLES,
    derandomize=True,
    database=None,
    deadline=None,
    print_blob=False,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


@FUZZ
@given(
    config=st.sampled_from(CONFIGS),
    tree=st.lists(tree_mutation, max_size=4),
    text=st.lists(text_mutation, max_size=2),
    keep_text=st.booleans(),
    mutate_scenario=st.booleans(),
)
def test_check_on_mutated_configs_exits_0_or_2_with_a_clear_message(
    tmp_path_factory, rss_guard, config, tree, text, keep_text, mutate_scenario
) -> None:
    work = tmp_path_factory.mktemp("fuzz")
    raw = config.read_bytes()
    doc = parse_yaml(raw.decode(), str(config))
    if mutate_scenario and isinstance(doc.get("scenario"), str) and doc["scenario"] in SCENARIOS:
        # the mutations go to the scenario file the config names, written next to it
        scenario_raw = SCENARIOS[doc["scenario"]].read_bytes()
        scenario = parse_yaml(scenario_raw.decode(), "scenario")
        for m in tree:
            scenario = _mutate_tree(scenario, m)
        scenario_bytes = scenario_raw if keep_text and not tree else _dump(scenario)
        for m in text:
            scenario_bytes = _mutate_text(scenario_bytes, m)
        (work / "scenario.yaml").write_bytes(scenario_bytes)
        doc["scenario"] = "scenario.yaml"
        out = _dump(doc)
    else:
        for m in tree:
            doc = _mutate_tree(doc, m)
        out = raw if keep_text and not tree else _dump(doc)
        for m in text:
            out = _mutate_text(out, m)
    path = work / "config.yaml"
    path.write_bytes(out)
    assert_clean_outcome(path, *run_check(path))


@pytest.mark.parametrize("config", CONFIGS, ids=[p.name for p in CONFIGS])
def test_shipped_configs_pass_the_property(config: Path) -> None:
    """The property holds, with exit 0, for every shipped config (the fuzzer's seeds)."""
    code, stdout, stderr, prepared = run_check(config)
    assert code == 0, stderr
    assert_clean_outcome(config, code, stdout, stderr, prepared)


@pytest.mark.parametrize(
    "target", ["/dev/zero", "/dev/null", "/", "/nonexistent/config.yaml", "/proc/self/status"]
)
def test_check_refuses_what_is_not_a_config_file(target: str) -> None:
    code, _, stderr, _ = run_check(Path(target))
    assert code == 2 and stderr.startswith(f"{target}: "), stderr
