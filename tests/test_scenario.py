"""Scenario files: shipped ones load; unknown keys, wrong types and bad ranges are refused."""

from __future__ import annotations

from pathlib import Path

import pytest

from drive_rl.config import load_scenario_file
from drive_rl.errors import ScenarioError
from drive_rl.traffic.scenario import load_scenario, scenario_paths

GOOD = """
name = "t"
backend = "highway"
[episode]
decision_period_s = 1.0
duration_s = 5.0
[highway]
env_id = "highway-fast-v0"
"""


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return path


def test_every_shipped_scenario_loads() -> None:
    shipped = scenario_paths()
    assert {"highway", "merge", "roundabout"} <= set(shipped)
    for name in shipped:
        scenario = load_scenario(name)
        assert scenario.name and scenario.backend in ("highway", "sumo")


def test_default_is_highway_fast() -> None:
    scenario = load_scenario("highway")
    assert scenario.highway is not None and scenario.highway.env_id == "highway-fast-v0"
    assert scenario.episode.max_decisions == 30


def test_folder_and_file_forms(tmp_path: Path) -> None:
    write(tmp_path, GOOD)
    assert load_scenario(tmp_path).episode.duration_s == 5.0
    assert load_scenario(tmp_path / "scenario.toml").name == "t"


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        (GOOD + "bogus = 1\n", "'bogus'"),
        (GOOD.replace("duration_s = 5.0", "duration_s = 5.0\nlength = 2"), "episode.'length'"),
        (GOOD.replace("duration_s = 5.0", 'duration_s = "long"'), "episode.duration_s"),
        (GOOD.replace("duration_s = 5.0", "duration_s = -5.0"), "episode.duration_s"),
        (GOOD.replace("duration_s = 5.0", "duration_s = true"), "episode.duration_s"),
        (GOOD.replace('backend = "highway"', 'backend = "carla"'), "backend"),
        (GOOD + "[reward]\nspeed_range_mps = [30.0, 20.0]\n", "reward.speed_range_mps"),
        (GOOD + "[observation]\nvehicles = 0\n", "observation.vehicles"),
        (GOOD + "[sumo]\nnet = 'x.net.xml'\n", "[sumo]"),
        ("name = 't'\n", "'backend'"),
        ("name = \n", "invalid TOML"),
    ],
)
def test_bad_keys_name_file_and_key(tmp_path: Path, text: str, needle: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(ScenarioError) as error:
        load_scenario_file(path)
    message = str(error.value)
    assert str(path) in message and needle in message
    assert "\n" not in message


def test_unknown_highway_config_key_is_refused(tmp_path: Path) -> None:
    from drive_rl.env.driving_env import DrivingEnv

    path = write(tmp_path, GOOD + "[highway.config]\nlanes_cont = 3\n")
    expected = r"scenario.toml: unknown key highway\.config\.'lanes_cont'"
    with pytest.raises(ScenarioError, match=expected):
        DrivingEnv(load_scenario_file(path))


def test_highway_defaults_from_the_cache_are_the_envs_own(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A parent checks a scenario against highway-env's ``default_config()`` as the cache
    keeps it (written by the first check, keyed by highway-env's source) without importing
    highway-env: the same dict for every env; an unreadable entry is computed and written
    again."""
    import json

    from drive_rl.traffic.highway import HIGHWAY_ENV_IDS
    from drive_rl.traffic.highway_defaults import _class_defaults, cached_highway_defaults

    monkeypatch.setenv("DRIVE_RL_CACHE", str(tmp_path))
    for env_id in HIGHWAY_ENV_IDS:
        first = cached_highway_defaults(env_id)  # computed, written
        (entry,) = (tmp_path / "highway-defaults").glob(f"{env_id}-*.json")
        assert cached_highway_defaults(env_id) == first == _class_defaults(env_id)
    entry.write_text("{not json", encoding="utf-8")
    assert cached_highway_defaults(env_id) == _class_defaults(env_id)
    assert json.loads(entry.read_text(encoding="utf-8")) == _class_defaults(env_id)


def test_mistyped_highway_config_value_is_refused(tmp_path: Path) -> None:
    from drive_rl.env.driving_env import DrivingEnv

    path = write(tmp_path, GOOD + "[highway.config]\nlanes_count = 'three'\n")
    with pytest.raises(ScenarioError, match=r"highway\.config\.lanes_count"):
        DrivingEnv(load_scenario_file(path))


@pytest.mark.parametrize(
    "line, hint",
    [
        ("policy_frequency = 2", "use [episode]"),
        ("observation = {type = 'Kinematics'}", "[observation]"),
    ],
)
def test_highway_config_keys_drive_rl_owns_are_refused(
    tmp_path: Path, line: str, hint: str
) -> None:
    from drive_rl.env.driving_env import DrivingEnv

    path = write(tmp_path, GOOD + f"[highway.config]\n{line}\n")
    key = line.split(" ")[0]
    with pytest.raises(ScenarioError, match=rf"highway\.config\.{key} is set by drive-rl") as err:
        DrivingEnv(load_scenario_file(path))
    assert hint in str(err.value)


def test_path_leaving_the_folder_is_refused(tmp_path: Path) -> None:
    text = (
        'name = "s"\nbackend = "sumo"\n[sumo]\nnet = "../outside.net.xml"\n'
        'routes = ["r.rou.xml"]\nego_route = "r0"\n'
    )
    with pytest.raises(ScenarioError, match="leaves the scenario folder"):
        load_scenario_file(write(tmp_path, text))


def test_unknown_scenario_name_lists_the_shipped_ones() -> None:
    with pytest.raises(ScenarioError, match=r"shipped: .*highway"):
        load_scenario("no-such-scenario")


def test_the_100k_teacher_is_highway_teacher_with_a_third_and_a_learning_rate_decay() -> None:
    """``highway-teacher-100k`` and its preset are the measured 100k setting (docs/
    generalisation-log.md, "The 100k budget"): highway-teacher's scenario but for the fade's
    share, and dqn-highway-teacher's preset plus the decay, applied by the scenario's name."""
    import dataclasses

    from drive_rl.agents.dqn import DQNConfig
    from drive_rl.training.presets import resolve_config

    base, long = load_scenario("highway-teacher"), load_scenario("highway-teacher-100k")
    assert long.safety.teacher_fade_share == 0.3333 and base.safety.teacher_fade_share == 0.5
    same_safety = dataclasses.replace(long.safety, teacher_fade_share=0.5)
    assert same_safety == base.safety
    for part in ("episode", "observation", "reward", "highway", "outcomes"):
        assert getattr(long, part) == getattr(base, part), part
    teacher = resolve_config(DQNConfig, "dqn", "highway-teacher")
    config = resolve_config(DQNConfig, "dqn", "highway-teacher-100k")
    assert (config.lr_decay_start, config.lr_decay_steps, config.lr_end) == (33333, 66667, 5e-5)
    decay = {"lr_decay_start": 0, "lr_decay_steps": 0, "lr_end": teacher.lr_end}
    assert dataclasses.replace(config, **decay) == dataclasses.replace(teacher, **decay)
