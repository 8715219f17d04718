"""The shield as a teacher that steps back (``env/teacher.py``): its interventions fade to none
over the training budget, deterministically for a seed and exactly across a resume.

Real highway-env, the real DQN through ``train``.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
from conftest import SHORT_SCENARIO, plain

from drive_rl.agents.dqn import DQNConfig
from drive_rl.config import SafetyConfig
from drive_rl.env.driving_env import DrivingEnv
from drive_rl.env.teacher import STAGES, intervene_probability, split_seed, stage_of, staged_seed
from drive_rl.errors import ScenarioError
from drive_rl.traffic.scenario import load_scenario
from drive_rl.training.checkpoint import load_checkpoint
from drive_rl.training.train import TrainSettings, train
from drive_rl.types import Maneuver

TEACHER = """
[safety]
shield = true
mask = false                # offer everything; replace failing picks (while it intervenes)
intervention_penalty = 1.0
teacher_fade = "linear"
teacher_fade_share = 0.5
"""


def test_the_fade_goes_from_p0_to_zero_over_its_share_of_the_budget() -> None:
    for fade in ("linear", "exponential"):
        config = SafetyConfig(shield=True, teacher_fade=fade, teacher_p0=0.8)
        ps = [intervene_probability(config, stage) for stage in range(STAGES + 1)]
        assert ps[0] == pytest.approx(0.8) and ps[-1] == 0.0
        assert all(a >= b for a, b in itertools.pairwise(ps))
    half = SafetyConfig(shield=True, teacher_fade="linear", teacher_fade_share=0.5)
    assert stage_of(0, 1000, half) == 0 and stage_of(250, 1000, half) == STAGES // 2
    assert stage_of(500, 1000, half) == STAGES == stage_of(900, 1000, half)
    # outside training (no stage), or without a fade, the shield always intervenes
    assert intervene_probability(half, None) == 1.0
    assert intervene_probability(SafetyConfig(shield=True), STAGES) == 1.0
    seed = 2**31 + 12345
    assert split_seed(staged_seed(seed, 0)) == (seed, 0)
    assert split_seed(staged_seed(seed, STAGES)) == (seed, STAGES) and split_seed(7) == (7, None)


def _episode(env: DrivingEnv, seed: int) -> list[tuple]:
    """FASTER, LANE_LEFT, LANE_RIGHT in turn on highway: which steps the shield intervened at,
    which picks failed its checks, and the traffic."""
    _, info = env.reset(seed=seed)
    trace = []
    picks = (Maneuver.FASTER, Maneuver.LANE_LEFT, Maneuver.LANE_RIGHT)
    for step in range(25):
        _, reward, terminated, truncated, info = env.step(int(picks[step % 3]))
        ego = info["snapshot"].ego
        trace.append((info["shield_intervened"], info["unsafe_pick"], reward, ego.x_m, ego.y_m))
        if terminated or truncated:
            break
    return trace


def test_a_faded_shield_only_judges_and_the_traffic_is_the_seeds(tmp_path: Path) -> None:
    path = tmp_path / "teacher.toml"
    path.write_text(SHORT_SCENARIO.replace("duration_s = 5.0", "duration_s = 40.0") + TEACHER)
    env = DrivingEnv(str(path))
    judged = path.with_name("judged.toml")
    judged.write_text(path.read_text().replace("shield = true", "shield = true\nintervene = false"))
    judging = DrivingEnv(str(judged))
    try:
        seed = 2**31 + 3
        start = _episode(env, staged_seed(seed, 0))  # p = 1: the shield as configured
        assert any(step[0] for step in start)
        assert start == _episode(env, staged_seed(seed, 0))  # the same for the same seed
        end = _episode(env, staged_seed(seed, STAGES))  # p = 0: no intervention at all
        assert not any(step[0] for step in end) and any(step[1] for step in end)
        assert end == _episode(judging, seed)  # exactly a shield that only judges
        middle = _episode(env, staged_seed(seed, STAGES // 2))
        assert middle == _episode(env, staged_seed(seed, STAGES // 2))
    finally:
        env.close()
        judging.close()


def test_a_bad_fade_names_the_file_and_key(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(SHORT_SCENARIO + TEACHER.replace('"linear"', '"cosine"'))
    with pytest.raises(ScenarioError, match=r"bad.toml: safety.teacher_fade: 'cosine'"):
        load_scenario(str(path))


def _train(scenario: Path, out: Path, resume: dict | None = None) -> None:
    settings = TrainSettings(
        scenario=str(scenario),
        agent="dqn",
        steps=160,
        seed=3,
        envs=1,
        checkpoint_every=80,
        eval_every=0,
        eval_episodes=0,
        record_every=0,
        log_every=40,
    )
    config = DQNConfig(hidden=(16,), buffer_size=500, batch_size=16, learning_starts=20)
    out.mkdir(exist_ok=True)
    train(settings, config, out, resume=resume, progress=False)


def test_training_fades_the_interventions_to_none_and_resumes_exactly(tmp_path: Path) -> None:
    scenario = tmp_path / "teacher.toml"
    scenario.write_text(SHORT_SCENARIO + TEACHER)
    straight, split = tmp_path / "straight", tmp_path / "split"
    _train(scenario, straight)
    lines = (straight / "metrics.jsonl").read_text().splitlines()
    episodes = [e for e in map(json.loads, lines) if e.get("kind") == "episode"]
    # an episode that began after half the budget (80 decisions) meets no intervention, though
    # its policy still picks what the shield judges unsafe; before, the shield intervened
    late = [e for e in episodes if e["step"] - e["length"] >= 80]
    early = [e for e in episodes if e["step"] <= 40]
    assert late and sum(e["shield_interventions"] for e in late) == 0
    assert sum(e["unsafe_picks"] for e in late) > 0
    assert sum(e["shield_interventions"] for e in early) > 0
    # the share of decisions at which it could intervene: all at first, none after the fade
    assert episodes[0]["shield_active"] == 1.0 and all(e["shield_active"] == 0 for e in late)
    # stopped at 80 decisions and resumed: the same run, bit for bit
    _train(scenario, split, resume=load_checkpoint(straight / "checkpoints" / "step-80.pt"))
    a = load_checkpoint(straight / "checkpoints" / "latest.pt")
    b = load_checkpoint(split / "checkpoints" / "latest.pt")
    for key in ("agent_state", "loop"):
        assert json.dumps(plain(a[key])) == json.dumps(plain(b[key])), key
    assert np.isfinite([e["return"] for e in episodes]).all()
