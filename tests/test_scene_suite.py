"""The scene suite (sims.scene_suite): deterministic, valid, and runnable by ``check``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

import run_campaign
from acquisition.scenario import load_scenario
from sims.scene_suite import (
    BISTATIC_BASE,
    BISTATIC_SEEDS,
    MONOSTATIC_BASE,
    MONOSTATIC_SEEDS,
    main,
    scene,
    suite,
)

KINDS = ("monostatic", "bistatic")


def test_the_suite_has_at_least_20_scenes_of_each_kind() -> None:
    assert len(MONOSTATIC_SEEDS) >= 20 and len(BISTATIC_SEEDS) >= 20
    for kind in KINDS:
        names = [s.name for s in suite(kind)]
        assert len(set(names)) == len(names)


@pytest.mark.parametrize("kind", KINDS)
def test_a_scene_is_the_same_for_the_same_seed(kind: str, tmp_path: Path) -> None:
    seed = (MONOSTATIC_SEEDS if kind == "monostatic" else BISTATIC_SEEDS)[3]
    a = scene(kind, seed).write(tmp_path / "a")
    b = scene(kind, seed).write(tmp_path / "b")
    assert a.read_bytes() == b.read_bytes()
    sa = a.parent / a.name.replace(".yaml", ".scenario.yaml")
    assert sa.read_bytes() == (b.parent / sa.name).read_bytes()
    other = scene(kind, seed + 1).write(tmp_path / "c")
    assert other.read_text() != a.read_text()


@pytest.mark.parametrize("kind", KINDS)
def test_the_suite_varies_its_floor_plans(kind: str) -> None:
    scenes = suite(kind)
    plans = {tuple(map(tuple, (w["a"] for w in s.base_doc["walls"]))) for s in scenes}
    assert len(plans) == len(scenes)
    descriptions = " ".join(s.description for s in scenes)
    words = (
        ("straight", "L corridor", "T corridor")
        if kind == "monostatic"
        else (
            "closed",
            "three walls",
            "two walls",
        )
    )
    assert all(w in descriptions for w in words)
    assert sum(len(s.objects) for s in scenes) > len(scenes)


def test_corridors_have_glass_openings_objects_and_turning_tracks() -> None:
    scenes = suite("monostatic")
    materials = {w["material"] for s in scenes for w in s.base_doc["walls"]}
    assert {"drywall", "glass", "concrete"} <= materials
    kinds = {o.name.split("-")[0] for s in scenes for o in s.objects}
    assert {"locker", "cabinet", "pillar"} <= kinds
    turns = [s for s in scenes if len(set(s.plan["headings_deg"])) > 1]
    assert len(turns) >= len(scenes) // 3
    assert any("side" in w["name"] for s in scenes for w in s.base_doc["walls"])


@pytest.mark.parametrize("kind", KINDS)
def test_configs_change_only_scene_fields_of_the_shipped_base(kind: str) -> None:
    s = suite(kind)[0]
    base = yaml.safe_load((MONOSTATIC_BASE if kind == "monostatic" else BISTATIC_BASE).read_text())
    doc = s.config_doc("x.scenario.yaml")
    changed = {k for k in set(base) | set(doc) if base.get(k) != doc.get(k)}
    assert changed - {"simulation"} <= {"name", "description", "scenario", "plan"}
    if "simulation" in changed:
        extra = {k for k in doc["simulation"] if doc["simulation"][k] != base["simulation"].get(k)}
        assert extra == {"channel"}


@pytest.mark.parametrize("kind", KINDS)
def test_every_scene_validates_and_passes_check(kind: str, tmp_path: Path, capsys) -> None:
    for s in suite(kind):
        config = s.write(tmp_path / s.name)
        scenario = load_scenario(config.parent / f"{s.name}.scenario.yaml")
        assert scenario.name == s.name
        s.campaign()  # the config model validates it
        assert run_campaign.main(["check", str(config)]) == 0, capsys.readouterr().err


def test_longer_cart_tracks_keep_the_scene_and_fit_every_corridor(tmp_path: Path, capsys) -> None:
    """``--cart-locations 11`` of bench/fidelity.py: the same corridor with an 11-location
    track, 1 m steps, that ``check`` accepts (every location inside the floor plan)."""
    for seed in MONOSTATIC_SEEDS:
        short, long = scene("monostatic", seed), scene("monostatic", seed, 11)
        assert long.scenario("raytrace").walls == short.scenario("raytrace").walls
        locations = np.asarray(long.campaign().plan.locations, dtype=float)
        assert len(locations) == 11
        steps = np.round(np.linalg.norm(np.diff(locations, axis=0), axis=1), 6)
        assert set(steps) <= {0.0, 0.5, 1.0}, steps  # 1 m, or the side step of a return
        config = long.write(tmp_path / long.name)
        assert run_campaign.main(["check", str(config)]) == 0, capsys.readouterr().err
    with pytest.raises(ValueError, match="cart_locations"):
        scene("monostatic", MONOSTATIC_SEEDS[0], 2)


def test_objects_become_point_scatterers_on_the_image_backend() -> None:
    s = next(x for x in suite("monostatic") if x.objects)
    image = s.scenario("image")
    assert {sc.name for sc in image.scatterers} == {o.name for o in s.objects}
    assert not getattr(image, "objects", [])
    rcs = {sc.name: sc.rcs_dbsm for sc in image.scatterers}
    for o in s.objects:
        if o.material == "metal":
            assert rcs[o.name] == 10.0  # the shipped corridor's locker
        else:
            assert rcs[o.name] < 10.0
    traced = s.scenario_doc("raytrace")
    assert {o["name"] for o in traced["objects"]} == {o.name for o in s.objects}
    assert traced["scatterers"] == []


def test_the_command_line_writes_a_scene_and_rejects_a_bad_kind(tmp_path: Path, capsys) -> None:
    assert main(["write", "bistatic", str(BISTATIC_SEEDS[0]), str(tmp_path)]) == 0
    written = Path(capsys.readouterr().out.strip())
    assert written.is_file() and run_campaign.main(["check", str(written)]) == 0
    with pytest.raises(SystemExit):
        main(["write", "tunnel", "1", str(tmp_path)])
    with pytest.raises(ValueError, match="seed"):
        scene("monostatic", -1)
