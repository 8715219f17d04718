"""Tabular Q-learning, SARSA and value / policy iteration; the time-to-collision grid they see.

The tiny task is deterministic and acyclic, so its optimal table is known by backward induction:
three states in a row, every maneuver moves one state on; LANE_LEFT ends the episode at once
(an exit worth 1.5), IDLE is worth 1.0, SLOWER 0.5, and the third state is the last.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
from gymnasium import spaces

from drive_rl.agents.base import Transition
from drive_rl.agents.tabular import (
    QLearning,
    QLearningConfig,
    Sarsa,
    SarsaConfig,
    epsilon_greedy_probs,
)
from drive_rl.agents.value_iteration import ModelBasedConfig, PolicyIteration, ValueIteration
from drive_rl.config import ObservationConfig
from drive_rl.env import ttc_grid
from drive_rl.env.observation import observation_size, observe
from drive_rl.training.checkpoint import load_checkpoint
from drive_rl.training.train import TrainSettings, train
from drive_rl.types import Maneuver, TrafficSnapshot, VehicleState

GAMMA = 0.9
N_STATES, N_ACTIONS = 3, 5
REWARD = {Maneuver.LANE_LEFT: 1.5, Maneuver.IDLE: 1.0, Maneuver.SLOWER: 0.5}
MASK = np.array([m in REWARD for m in Maneuver])  # LANE_RIGHT and FASTER never available
SPACES = (spaces.Box(0.0, 1.0, (N_STATES,), np.float32), spaces.Discrete(N_ACTIONS))


def _one_hot(state: int) -> np.ndarray:
    return np.eye(N_STATES, dtype=np.float32)[state]


def _step(state: int, action: int) -> tuple[float, int, bool]:
    """(reward, next state, terminated)."""
    reward = REWARD[Maneuver(action)]
    ended = action == Maneuver.LANE_LEFT or state == N_STATES - 1
    return reward, min(state + 1, N_STATES - 1), ended


def _backward_induction(next_value) -> np.ndarray:  # type: ignore[no-untyped-def]
    """The task's table where a state's value is ``next_value(q_row)``; unavailable: nan."""
    q = np.full((N_STATES, N_ACTIONS), np.nan)
    for s in reversed(range(N_STATES)):
        for a in np.flatnonzero(MASK):
            reward, s_next, ended = _step(s, int(a))
            q[s, a] = reward if ended else reward + GAMMA * next_value(q[s_next])
    return q


OPTIMAL_Q = _backward_induction(lambda row: np.nanmax(row))


def _run(agent, episodes: int) -> None:  # type: ignore[no-untyped-def]
    for _ in range(episodes):
        state, ended = 0, False
        while not ended:
            obs = _one_hot(state)[None]
            action = int(agent.act(obs, MASK[None], explore=True).actions[0])
            reward, s_next, ended = _step(state, action)
            agent.observe(
                Transition(
                    obs=obs,
                    mask=MASK[None],
                    actions=np.array([action]),
                    rewards=np.array([reward], np.float32),
                    next_obs=_one_hot(s_next)[None],
                    next_mask=MASK[None],
                    terminated=np.array([ended]),
                    truncated=np.array([False]),
                )
            )
            state = s_next


def test_q_learning_learns_the_optimal_table_off_policy() -> None:
    # behaviour: uniformly random (epsilon 1); target: greedy. alpha 1 on a deterministic task
    config = QLearningConfig(gamma=GAMMA, alpha=1.0, epsilon_start=1.0, epsilon_end=1.0)
    agent = QLearning(*SPACES, config, seed=0)
    _run(agent, 300)
    np.testing.assert_allclose(agent.q[:, MASK], OPTIMAL_Q[:, MASK], rtol=0, atol=1e-12)
    assert np.all(agent.q[:, ~MASK] == 0.0)  # never available, never touched


def test_expected_sarsa_learns_its_epsilon_greedy_policys_table() -> None:
    epsilon = 0.3
    config = SarsaConfig(
        gamma=GAMMA, alpha=1.0, epsilon_start=epsilon, epsilon_end=epsilon, expected=True
    )
    agent = Sarsa(*SPACES, config, seed=1)
    _run(agent, 300)
    on_policy = _backward_induction(
        lambda row: epsilon_greedy_probs(np.nan_to_num(row), MASK, epsilon) @ np.nan_to_num(row)
    )
    np.testing.assert_allclose(agent.q[:, MASK], on_policy[:, MASK], rtol=0, atol=1e-12)
    # on-policy: exploring costs value, so its table lies below the optimal one
    assert np.all(on_policy[:2, MASK] < OPTIMAL_Q[:2, MASK] + 1e-12)
    assert on_policy[0, Maneuver.IDLE] < OPTIMAL_Q[0, Maneuver.IDLE] - 0.1


def test_greedy_sarsa_with_optimistic_values_finds_the_optimal_policy_and_values() -> None:
    # epsilon 0: SARSA's a' is the greedy one; optimism makes it try every maneuver
    config = SarsaConfig(gamma=GAMMA, alpha=1.0, epsilon_start=0.0, epsilon_end=0.0, q_init=10.0)
    agent = Sarsa(*SPACES, config, seed=2)
    _run(agent, 60)
    greedy = np.where(MASK, agent.q, -np.inf).argmax(axis=1)
    assert list(greedy) == list(np.nanargmax(OPTIMAL_Q, axis=1))
    rows = np.arange(N_STATES)
    np.testing.assert_allclose(agent.q[rows, greedy], np.nanmax(OPTIMAL_Q, axis=1), atol=1e-12)


@pytest.mark.parametrize("cls", [ValueIteration, PolicyIteration])
def test_value_and_policy_iteration_solve_the_hand_built_mdp(cls) -> None:  # type: ignore[no-untyped-def]
    config = ModelBasedConfig(gamma=GAMMA, solve_every=10**6, tolerance=1e-12)
    agent = cls(*SPACES, config, seed=0)
    _run(agent, 100)  # epsilon 1 at first: every maneuver tried in every state
    trace = agent.solve()
    np.testing.assert_allclose(agent.q[:, MASK], OPTIMAL_Q[:, MASK], rtol=0, atol=1e-9)
    assert list(agent.policy()) == list(np.nanargmax(OPTIMAL_Q, axis=1))
    assert trace[-1] < 1e-12 and len(trace) < 100
    if cls is ValueIteration:  # a contraction: the residual falls every sweep, to 0 here
        assert all(b <= a for a, b in itertools.pairwise(trace))


def test_value_iteration_contracts_by_gamma_on_a_stochastic_mdp() -> None:
    """A hand-built MDP with a loop and noise (a state that stays with probability 0.5)."""
    agent = ValueIteration(*SPACES, ModelBasedConfig(gamma=GAMMA, tolerance=1e-10), seed=0)
    rng = np.random.default_rng(0)
    for _ in range(2000):
        s = int(rng.integers(N_STATES))
        a = int(rng.choice(np.flatnonzero(MASK)))
        ended = a == Maneuver.LANE_LEFT
        s_next = s if rng.random() < 0.5 else (s + 1) % N_STATES
        agent.model.add(s, MASK, a, REWARD[Maneuver(a)], s_next, ended)
    trace = agent.solve()
    residuals = np.array(trace)
    assert residuals[-1] < 1e-10
    large = residuals[:-1] > 1e-7  # below, rounding shows in the ratio
    ratios = residuals[1:][large] / residuals[:-1][large]
    assert np.all(ratios <= GAMMA * (1 + 1e-6))  # || T V - T W || <= gamma || V - W ||
    # the solution is a fixed point of the estimated Bellman operator
    solver_q = agent.q
    from drive_rl.agents.value_iteration import Solver

    solver = Solver(agent.model, GAMMA)
    np.testing.assert_allclose(solver.q(solver.greedy_values(solver_q)), solver_q, atol=1e-9)


def test_table_checkpoint_round_trip_and_refuses_another_grid() -> None:
    config = SarsaConfig(gamma=GAMMA, alpha=0.5, epsilon_decay_steps=50)
    agent = Sarsa(*SPACES, config, seed=3)
    _run(agent, 7)
    copy = Sarsa(*SPACES, config, seed=99)
    copy.load_state_dict(agent.state_dict())
    _run(agent, 5)
    _run(copy, 5)
    np.testing.assert_array_equal(agent.q, copy.q)
    bigger = Sarsa(spaces.Box(0.0, 1.0, (4,), np.float32), SPACES[1], config, seed=0)
    with pytest.raises(ValueError, match="3 states"):
        bigger.load_state_dict(agent.state_dict())


def test_tabular_agents_refuse_a_non_one_hot_observation() -> None:
    agent = QLearning(*SPACES, QLearningConfig(), seed=0)
    with pytest.raises(Exception, match="ttc_grid"):
        agent.act(np.array([[0.5, 0.5, 0.0]], np.float32), MASK[None], explore=False)


# --- the time-to-collision grid -------------------------------------------------------------------
def _vehicle(x: float, y: float, speed: float, lane: int, name: str = "v") -> VehicleState:
    return VehicleState(name, x, y, 0.0, speed, lane)


def test_ttc_grid_bins_each_lane_and_the_speed() -> None:
    config = ObservationConfig(kind="ttc_grid", ttc_horizon_s=8.0, ttc_bins=4)
    # ego in the middle lane (y = 0; lane to the left is y = +4) at a target of 25 m/s
    snapshot = TrafficSnapshot(
        time_s=0.0,
        ego=_vehicle(0.0, 0.0, 25.0, 1, "ego"),
        others=(
            _vehicle(35.0, 0.0, 20.0, 1),  # own lane: gap 30 m, closing 5 m/s: 6 s -> bin 3
            _vehicle(-25.0, 4.0, 35.0, 0),  # left, behind: gap 20 m, closing 10 m/s: 2 s -> 1
            _vehicle(60.0, -4.0, 30.0, 2),  # right, ahead and faster: never -> free (4)
        ),
        available=tuple(Maneuver),
        lane_count=3,
        target_speed_mps=25.0,
    )
    np.testing.assert_allclose(ttc_grid.lane_times_to_collision(snapshot, config), [2, 6, np.inf])
    obs = observe(snapshot, config)
    assert obs.shape == (observation_size(config),) == (375,)
    assert obs.sum() == 1.0
    assert ttc_grid.decode(int(obs.argmax()), config) == (1, 1, 3, 4)
    # the leftmost lane has no lane to its left: that bin reads 0 (blocked)
    leftmost = TrafficSnapshot(
        time_s=0.0,
        ego=_vehicle(0.0, 0.0, 30.0, 0, "ego"),
        others=(),
        available=tuple(Maneuver),
        lane_count=3,
        target_speed_mps=30.0,
    )
    assert ttc_grid.decode(ttc_grid.state_index(leftmost, config), config) == (2, 0, 4, 4)


def test_ttc_grid_refuses_an_unknown_kind() -> None:
    with pytest.raises(Exception, match=r"observation\.kind"):
        observation_size(ObservationConfig(kind="pixels"))


# --- through the one loop on the real highway-env -------------------------------------------------
def _settings(agent: str, steps: int) -> TrainSettings:
    return TrainSettings(
        scenario="highway-ttc",
        agent=agent,
        steps=steps,
        seed=5,
        checkpoint_every=10**6,
        eval_every=0,
        eval_episodes=2,
        record_every=0,
        log_every=20,
    )


def test_sarsa_resumes_its_table_exactly_on_the_ttc_grid(tmp_path: Path) -> None:
    config = SarsaConfig(epsilon_decay_steps=60)
    straight, split = tmp_path / "straight", tmp_path / "split"
    straight.mkdir()
    split.mkdir()
    train(_settings("sarsa", 80), config, straight, progress=False)
    train(_settings("sarsa", 37), config, split, progress=False)  # stops mid-episode
    middle = load_checkpoint(split / "checkpoints" / "latest.pt")
    assert middle["agent_state"]["pending"]  # a step waiting for its a'
    train(_settings("sarsa", 80), config, split, resume=middle, progress=False)
    a = load_checkpoint(straight / "checkpoints" / "latest.pt")["agent_state"]
    b = load_checkpoint(split / "checkpoints" / "latest.pt")["agent_state"]
    assert a["q"].abs().sum() > 0
    assert a["q"].equal(b["q"]) and a["visits"].equal(b["visits"])
    assert a["pending"] == b["pending"]


def test_value_iteration_converges_on_the_ttc_grid(tmp_path: Path) -> None:
    config = ModelBasedConfig(solve_every=40, tolerance=1e-8)
    (tmp_path / "vi").mkdir()
    result = train(_settings("value-iteration", 80), config, tmp_path / "vi", progress=False)
    records = [json.loads(line) for line in (tmp_path / "vi" / "metrics.jsonl").open()]
    solves = [r for r in records if "bellman_residual" in r]
    assert len(solves) == 2
    assert all(r["bellman_residual"] < 1e-8 and 1 < r["sweeps"] < 1000 for r in solves)
    state = load_checkpoint(tmp_path / "vi" / "checkpoints" / "latest.pt")["agent_state"]
    assert len(state["residuals"]) == 2 and state["residuals"][1][-1] < 1e-8
    assert state["policy"].shape == (375,)
    assert result.final_eval is not None  # the policy drives: evaluated like any checkpoint
