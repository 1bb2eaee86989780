"""Scenario files: the shipped floor plans and the errors a bad file produces."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest

from acquisition.scenario import (
    DEFAULT_MATERIALS,
    SCENARIO_DIR,
    Scenario,
    ScenarioNotFoundError,
    find_scenario,
    load_scenario,
)
from instruments.validation import ConfigError
from sims.channel import trace_paths


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "scenario.yaml"
    p.write_text(textwrap.dedent(text), encoding="utf-8")
    return p


def _config_error(tmp_path: Path, text: str) -> str:
    with pytest.raises(ConfigError) as info:
        load_scenario(_write(tmp_path, text))
    return str(info.value)


# -- shipped scenarios -------------------------------------------------------------------


def test_bare_names_resolve_to_shipped_files() -> None:
    assert find_scenario("tampere_corridor") == SCENARIO_DIR / "tampere_corridor.yaml"
    assert find_scenario("tampere-corridor") == SCENARIO_DIR / "tampere_corridor.yaml"
    assert find_scenario("empty_hall.yaml") == SCENARIO_DIR / "empty_hall.yaml"
    with pytest.raises(ScenarioNotFoundError, match="empty_hall"):
        find_scenario("no_such_place")
    with pytest.raises(ConfigError, match="no scenario file"):
        load_scenario("no_such_place")


def test_corridor_is_2_by_60_m_with_side_corridors_and_lockers() -> None:
    sc = load_scenario("tampere_corridor")
    walls = sc.walls_array()
    assert walls.shape == (len(sc.walls), 2, 2)
    # The main corridor: walls along y = 0 and y = 2 spanning x = 0 .. 60 m (sec. V-A).
    horizontal = np.isclose(walls[:, 0, 1], walls[:, 1, 1])
    south = horizontal & np.isclose(walls[:, 0, 1], 0.0)
    north = horizontal & np.isclose(walls[:, 0, 1], 2.0)
    south_len = np.abs(walls[south, 1, 0] - walls[south, 0, 0]).sum()
    north_len = np.abs(walls[north, 1, 0] - walls[north, 0, 0]).sum()
    assert south_len == pytest.approx(60.0)
    assert north_len == pytest.approx(60.0 - 3 * 2.0)  # three 2 m side-corridor openings
    x0, y0, x1, _ = sc.bounds()
    assert (x0, x1) == (0.0, 60.0) and y0 == 0.0
    names = {w.name for w in sc.walls}
    for side in "ABC":
        assert {f"{side}-west", f"{side}-east"} <= names
    lockers = {s.name: s for s in sc.scatterers}
    assert set(lockers) == {"locker-D", "locker-E", "locker-F"}
    for s in lockers.values():
        assert 0.0 < s.position[1] < 2.0 and 30.0 < s.position[0] < 60.0
    assert "glass" in {w.material for w in sc.walls}
    assert sc.materials["glass"].scattering == 0.0  # no diffuse scattering on glass (V-C)


def _ue_zone() -> np.ndarray:
    # As documented in empty_hall.yaml: 10 columns x 5 rows, 0.8 m apart.
    xs = 1.667 + 0.8 * np.arange(10)
    ys = 1.490 + 0.8 * np.arange(5)
    return np.array([(x, y) for x in xs for y in ys])


def test_empty_hall_pa_and_wall1_virtual_anchor_match_the_paper() -> None:
    sc = load_scenario("empty_hall")
    pa = np.array(sc.anchor("PA").position)
    assert pa == pytest.approx([5.667, 6.290], abs=1e-12)
    (wall1,) = [w for w in sc.walls if w.name == "wall-1"]
    # VA = mirror image of PA across wall 1, which the paper gives as (5.667, 9.030).
    y_wall = wall1.a[1]
    assert wall1.a[1] == wall1.b[1]
    va = np.array([pa[0], 2 * y_wall - pa[1]])
    assert va == pytest.approx([5.667, 9.030], abs=1e-9)


def test_empty_hall_gives_los_plus_one_reflection_per_wall_over_the_ue_zone() -> None:
    sc = load_scenario("empty_hall")
    pa = sc.anchor("PA").position
    zone = _ue_zone()
    assert len(zone) == 50
    for ue in zone:
        paths = trace_paths(
            sc, pa, ue, carrier_hz=28e9, max_reflection_order=1, include_diffuse=False
        )
        assert paths.counts()["los"] == 1
        walls_hit = sorted(w for (w,) in paths.of_kind("reflection").wall_index)
        assert walls_hit == [0, 1, 2]  # walls 1, 2, 3 each give exactly one specular path


# -- bad files ---------------------------------------------------------------------------

GOOD_WALL = "{a: [0.0, 0.0], b: [5.0, 0.0], material: drywall}"


def test_defaults_apply_per_name_and_file_entries_override() -> None:
    sc = Scenario.model_validate(
        {
            "name": "t",
            "materials": {"drywall": {"reflection_loss_db": 9.0, "scattering": 0.1}},
            "walls": [{"a": [0, 0], "b": [1, 0], "material": "concrete"}],
        }
    )
    assert sc.materials["drywall"].reflection_loss_db == 9.0
    assert sc.materials["concrete"] == DEFAULT_MATERIALS["concrete"]
    assert sc.material_of(0).reflection_amplitude == pytest.approx(10 ** (-4.0 / 20))


# each bad file, and what its error must name: the key path, the bad value, what is known
BAD_FILES = [
    (
        "unknown key",
        """\
        name: t
        walls:
          - {a: [0, 0], b: [1, 0], material: drywall, colour: red}
        """,
        ["walls[0].colour", "unknown key"],
    ),
    (
        "wrong type",
        f"""\
        name: t
        walls:
          - {GOOD_WALL}
          - {{a: [0, 0], b: [one, 0], material: drywall}}
        scatterers:
          - {{name: s, position: [1, 1], rcs_dbsm: loud}}
        """,
        ["walls[1].b", "'one'", "scatterers[0].rcs_dbsm", "'loud'"],
    ),
    (
        "unknown material",
        f"""\
        name: t
        walls:
          - {GOOD_WALL}
          - {{a: [0, 0], b: [0, 3], material: cheese}}
        """,
        ["walls[1].material", "'cheese'", "drywall"],  # drywall: it lists what is known
    ),
    (
        "zero-length wall",
        """\
        name: t
        walls:
          - {a: [2.0, 3.0], b: [2.0, 3.0], material: metal}
        """,
        ["walls[0]", "zero length"],
    ),
    (
        "out-of-range material and units",
        """\
        name: t
        units: ft
        materials:
          tin: {reflection_loss_db: -1.0, scattering: 1.5}
        """,
        ["units", "materials.tin.reflection_loss_db", "materials.tin.scattering"],
    ),
    (
        "duplicate scatterer names",
        """\
        name: t
        scatterers:
          - {name: pillar, position: [1, 1], rcs_dbsm: 0}
          - {name: pillar, position: [2, 1], rcs_dbsm: 0}
        """,
        ["scatterers[1].name"],
    ),
    (
        "every problem at once",
        """\
        name: t
        walls:
          - {a: [0, 0], b: [1, 0], material: cheese}
          - {a: [0, 0], b: [0, 0], material: metal}
          - {a: [0, 0], b: [1, x], material: metal}
        """,
        ["3 problem(s)", "walls[0].material", "walls[1]", "walls[2].b"],
    ),
]


@pytest.mark.parametrize(("what", "text", "named"), BAD_FILES, ids=[b[0] for b in BAD_FILES])
def test_a_bad_file_is_an_error_naming_its_paths(
    tmp_path: Path, what: str, text: str, named: list[str]
) -> None:
    msg = _config_error(tmp_path, text)
    for part in named:
        assert part in msg, (what, part)
