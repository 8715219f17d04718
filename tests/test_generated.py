"""Generated SUMO maps, mixes of scenarios, and the observation check (issue 27, items 2 and 3).

Real netgenerate, randomTrips and duarouter build the maps, real libsumo drives on them, real
highway-env plays the mix that trains and resumes; the CLI runs once where its exit matters.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, main_cli, run_cli

from drive_rl.agents.dqn import DQNConfig
from drive_rl.config import HELD_OUT_MAP_SEED
from drive_rl.env.driving_env import DrivingEnv
from drive_rl.errors import ScenarioError
from drive_rl.traffic.generated import EGO_FILE, NET_FILE, ROUTE_FILE, map_folder, map_scenario
from drive_rl.traffic.maps import map_seed_for, member_for
from drive_rl.traffic.scenario import load_scenario
from drive_rl.traffic.sumo_files import prepare
from drive_rl.training.checkpoint import load_checkpoint, save_checkpoint
from drive_rl.training.seeds import train_seed
from drive_rl.training.train import TrainSettings, train

TINY = REPO / "tests" / "data" / "generated-tiny"


@pytest.fixture(scope="module")
def map_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One cache folder for the module's maps (each built once)."""
    return tmp_path_factory.mktemp("maps")


def _map_files(folder: Path) -> dict[str, bytes]:
    return {name: (folder / name).read_bytes() for name in (NET_FILE, ROUTE_FILE, EGO_FILE)}


def test_a_generated_map_is_checked_and_the_same_for_its_seed(
    map_cache: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    family = load_scenario(TINY)
    monkeypatch.setenv("DRIVE_RL_CACHE", str(map_cache))
    first = map_scenario(family, 0)
    assert first.folder.is_relative_to(map_cache)
    # the same validation pass as a hand-written scenario ran on it (and left its mark)
    assert any(p.name.startswith("checked-") for p in first.folder.iterdir())
    assert first.sumo is not None and len(first.sumo.ego_edges) >= 3
    # a checked map is prepared without its network read again, to the same inputs
    assert map_folder(first) == first.folder
    assert prepare(first, checked=True) == prepare(first)
    monkeypatch.setenv("DRIVE_RL_CACHE", str(tmp_path))  # built again, from nothing
    again = map_scenario(family, 0)
    assert again.folder.is_relative_to(tmp_path)
    assert _map_files(again.folder) == _map_files(first.folder)  # byte for byte
    monkeypatch.setenv("DRIVE_RL_CACHE", str(map_cache))
    other = map_scenario(family, 1)
    assert other.folder != first.folder
    assert _map_files(other.folder)[NET_FILE] != _map_files(first.folder)[NET_FILE]


def test_training_and_held_out_episodes_never_share_a_map() -> None:
    family = load_scenario(TINY)
    trained = {
        map_seed_for(family, train_seed(s, i, k))
        for s in range(3)
        for i in range(2)
        for k in range(50)
    }
    held_out = {map_seed_for(family, seed) for seed in range(1000)}
    assert trained == {0, 1, 2, 3}
    assert held_out == {HELD_OUT_MAP_SEED, HELD_OUT_MAP_SEED + 1}


def test_episodes_switch_maps_in_one_process_and_replay_bit_for_bit(
    map_cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("DRIVE_RL_CACHE", str(map_cache))  # maps 0 and 1, built above
    env = DrivingEnv(str(TINY))
    family = env.scenario
    on_map = {map_seed_for(family, train_seed(0, 0, k)): train_seed(0, 0, k) for k in range(20)}
    seeds = [on_map[0], on_map[1], on_map[0]]  # a map, another one (a libsumo reload), again
    try:
        runs = [_drive(env, seed) for seed in seeds]
    finally:
        env.close()
    assert [map_seed for map_seed, _ in runs] == [0, 1, 0]
    assert not np.array_equal(runs[0][1][0], runs[1][1][0])  # another road, another start
    assert np.array_equal(runs[0][1], runs[2][1])  # after another map, the same episode again
    # a warm-up of a generated map is saved once beside its files, for every later backend
    # (another worker, another run): a new one loads it, simulates none, drives the same episode
    folder = map_scenario(family, 0).folder
    assert any(p.name.startswith("warmup-") for p in folder.iterdir())
    fresh = DrivingEnv(str(TINY))
    try:
        again = _drive(fresh, seeds[0])
        assert fresh.backend.warmups_simulated == 0  # type: ignore[union-attr]
    finally:
        fresh.close()
    assert np.array_equal(again[1], runs[0][1])


def _drive(env: DrivingEnv, seed: int) -> tuple[int, np.ndarray]:
    """An episode's map seed and its observations over a few fixed maneuvers."""
    obs, info = env.reset(seed=seed)
    trace = [obs]
    for action in [3, 1, 1, 4, 1, 3, 1, 1]:
        obs, _reward, terminated, truncated, _info = env.step(action)
        trace.append(obs)
        if terminated or truncated:
            break
    return info["map_seed"], np.array(trace)


def test_a_bad_generator_key_is_one_line_naming_it(tmp_path: Path) -> None:
    text = (TINY / "scenario.toml").read_text().replace('kinds = ["grid"]', 'kinds = ["hex"]')
    (tmp_path / "scenario.toml").write_text(text)
    with pytest.raises(ScenarioError, match=r"sumo\.generate\.kinds\[0\]: 'hex' is not one of"):
        load_scenario(tmp_path)


# --- mixes ---------------------------------------------------------------------------------
_MEMBER = """
name = "{name}"
backend = "highway"

[episode]
duration_s = 4.0

[reward]
collision = {collision}
high_speed = {speed}
right_lane = 0.0
normalize = false

[highway]
env_id = "highway-fast-v0"

[highway.config]
lanes_count = {lanes}
vehicles_count = 8
"""


def _write_mix(folder: Path) -> Path:
    """A mix of two highway scenarios; the first one's rewards are all zero, so an episode's
    return tells which member it played."""
    (folder / "zero.toml").write_text(
        _MEMBER.format(name="zero", collision=0.0, speed=0.0, lanes=2)
    )
    (folder / "paid.toml").write_text(
        _MEMBER.format(name="paid", collision=-1.0, speed=1.0, lanes=3)
    )
    mix = folder / "mix.toml"
    mix.write_text(
        'name = "two"\n[mix]\nscenarios = ["zero.toml", "paid.toml"]\nweights = [1, 2]\n'
    )
    return mix


def _episodes(run_dir: Path) -> list[dict]:
    lines = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return [line for line in lines if line["kind"] == "episode"]


def test_a_mix_draws_its_maps_by_the_seed_plan_and_resumes_bit_for_bit(tmp_path: Path) -> None:
    mix = _write_mix(tmp_path)
    config = DQNConfig(hidden=(16,), buffer_size=100, batch_size=8, learning_starts=8)

    def settings(steps: int) -> TrainSettings:
        return TrainSettings(
            scenario=str(mix), steps=steps, seed=3, envs=1, checkpoint_every=10**6,
            eval_every=0, eval_episodes=1, record_every=0, log_every=10,
        )  # fmt: skip

    straight, split = tmp_path / "straight", tmp_path / "split"
    straight.mkdir()
    split.mkdir()
    train(settings(24), config, straight, progress=False)
    ends = {line["step"] for line in _episodes(straight)}
    middle_steps = next(s for s in range(12, 24) if s not in ends)
    train(settings(middle_steps), config, split, progress=False)
    middle = load_checkpoint(split / "checkpoints" / "latest.pt")
    train(settings(24), config, split, resume=middle, progress=False)
    a = load_checkpoint(straight / "checkpoints" / "latest.pt")
    b = load_checkpoint(split / "checkpoints" / "latest.pt")
    assert json.dumps(a["loop"], default=str) == json.dumps(b["loop"], default=str)
    assert _episodes(straight) == _episodes(split)
    # the k-th episode played the member its seed draws: "zero" pays nothing, "paid" does
    scenario = load_scenario(mix)
    played = [line["return"] == 0.0 for line in _episodes(straight)]
    drawn = [member_for(scenario, train_seed(3, 0, k)).name == "zero" for k in range(len(played))]
    assert played == drawn and any(drawn) and not all(drawn)


def test_each_recorded_episode_of_a_mix_gets_the_road_of_its_own_map(tmp_path: Path) -> None:
    """What a recorder draws: the road of the map the episode drives on, not of the env's first
    (worker processes: the road crosses a pipe in the reset info when the map changed)."""
    from drive_rl.agents.baselines import Idle
    from drive_rl.training.local_pool import LocalPool
    from drive_rl.training.loop import EpisodeLoop

    class Roads:
        def __init__(self) -> None:
            self.seen: list[tuple[str, int]] = []

        def keeps(self, episode: int) -> bool:
            return episode != 1  # one not kept: its map's road is not sent, the next must be

        def episode_start(self, env_index, episode, road, info):  # type: ignore[no-untyped-def]
            self.seen.append((info["map"], len(road.lanes)))

        def step(self, *args):  # type: ignore[no-untyped-def]
            pass

        def episode_end(self, *args):  # type: ignore[no-untyped-def]
            pass

        def close(self) -> None:
            pass

    hook = Roads()
    pool = LocalPool(load_scenario(_write_mix(tmp_path)), 2)
    try:
        agent = Idle(pool.observation_space, pool.action_space)
        seeds = lambda i, k: (300 + 2 * k + i, True)  # noqa: E731
        loop = EpisodeLoop(pool, agent, seeds, explore=False, learn=False, hooks=[hook])
        loop.start()
        while len(hook.seen) < 10:
            loop.step()
    finally:
        pool.close()
    assert {name for name, _ in hook.seen} == {"zero", "paid"}, hook.seen  # both maps met
    assert all(lanes == {"zero": 2, "paid": 3}[name] for name, lanes in hook.seen), hook.seen


def test_a_mix_of_other_observations_is_refused_in_one_line_by_the_cli() -> None:
    done = run_cli("train", "--scenario", "sumo-arterial,highway", "--steps", "1", timeout=120)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr
    assert "observation.max_speed_mps: 40.0 here, 20.0 in sumo-arterial" in lines[0]


def test_a_bad_entry_of_a_mix_on_the_command_line_is_named_as_written(tmp_path: Path) -> None:
    """Before, train turned every entry into a path of the current folder first: an empty one
    read as ``./scenario.toml``, an unknown name as ``/that/folder/NAME``."""
    for given, said in (
        ("highway,", "scenario list 'highway,': an empty entry"),
        ("highway,no-such-map", "unknown scenario 'no-such-map' (shipped: "),
    ):
        done = main_cli("train", "--scenario", given, "--steps", "1", "--out", str(tmp_path / "r"))
        assert done.returncode == 2, done.stderr
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and said in lines[0], lines
        assert not (tmp_path / "r").exists()
    # an empty --scenario read as "none given" and trained on the default, highway
    for command in (("train", "--steps", "1", "--out", str(tmp_path / "r")), ("eval",), ("sweep",)):
        done = main_cli(command[0], "--scenario", " ", *command[1:])
        assert done.returncode == 2, done.stderr
        assert "argument --scenario: ' ': an empty scenario" in done.stderr.strip(), done.stderr
        assert len(done.stderr.strip().splitlines()) == 1
        assert not (tmp_path / "r").exists()


def test_eval_refuses_a_checkpoint_trained_with_another_observation(
    trained_run: tuple[Path, Path], tmp_path: Path
) -> None:
    scenario, run_dir = trained_run
    other = tmp_path / "slow.toml"
    other.write_text(
        scenario.read_text().replace(
            "[highway]", "[observation]\nmax_speed_mps = 20.0\n\n[highway]"
        )
    )
    done = main_cli("eval", str(run_dir), "--scenario", str(other), "--episodes", "1")
    assert done.returncode == 2, done.stderr
    assert f"observation.max_speed_mps: 20.0 here, 40.0 in {scenario}" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1
    # judged by the checkpoint's own record: its training scenario's file need not be there
    # (a checkpoint copied from another machine)
    state = load_checkpoint(run_dir / "checkpoints" / "latest.pt")
    assert state["observation"]["max_speed_mps"] == 40.0
    state["scenario"] = str(tmp_path / "elsewhere" / "short.toml")
    copied = tmp_path / "copied" / "checkpoints" / "latest.pt"
    save_checkpoint([copied], state)
    done = main_cli("eval", str(copied), "--scenario", str(other), "--episodes", "1")
    assert done.returncode == 2, done.stderr
    assert "observation.max_speed_mps: 20.0 here, 40.0 in " in done.stderr, done.stderr
    # the same observation, another decision period: each maneuver held a fifth as long
    halved = tmp_path / "halved.toml"
    halved.write_text(
        scenario.read_text().replace("decision_period_s = 1.0", "decision_period_s = 0.2")
    )
    done = main_cli("eval", str(copied), "--scenario", str(halved), "--episodes", "1")
    assert done.returncode == 2, done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert "episode.decision_period_s: 0.2 here, 1.0 in " in done.stderr, done.stderr


def test_resume_refuses_a_scenario_whose_observation_changed_since_the_run_began(
    tmp_path: Path,
) -> None:
    """The scenario file edited after training (another ``max_speed_mps``: the network still
    fits, its inputs would mean something else): one line naming the key, nothing written.
    Before, the run resumed silently and its next checkpoint recorded the new setting."""
    from conftest import SHORT_SCENARIO, write_short_scenario

    scenario, run_dir = write_short_scenario(tmp_path), tmp_path / "run"
    done = main_cli(
        "train", "--scenario", str(scenario), "--agent", "dqn", "--steps", "6", "--out",
        str(run_dir), "--eval-every", "0", "--eval-episodes", "0", "--record-every", "0",
        "--no-progress", "--set", "hidden=[8]", "--set", "learning_starts=2",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    written = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}
    scenario.write_text(
        scenario.read_text().replace(
            "[highway]", "[observation]\nmax_speed_mps = 20.0\n\n[highway]"
        )
    )
    done = main_cli("train", "--resume", str(run_dir), "--steps", "12", "--no-progress")
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert "observation.max_speed_mps: 20.0 here, 40.0 in the checkpoint" in lines[0], lines
    assert {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()} == written
    # the observation put back, the decision period changed: refused as well
    scenario.write_text(
        SHORT_SCENARIO.replace("decision_period_s = 1.0", "decision_period_s = 0.2")
    )
    done = main_cli("train", "--resume", str(run_dir), "--steps", "12", "--no-progress")
    assert done.returncode == 2, done.stderr
    assert "episode.decision_period_s: 0.2 here, 1.0 in the checkpoint" in done.stderr
    assert {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()} == written


def test_signal_phases_vary_with_the_episode_seed_on_a_hand_written_network() -> None:
    """Two episodes from the same saved warm-up (seed modulo warmup_states) and the same extra
    traffic meet the signals at other phases: the shift drawn from the seed; the same seed
    meets them the same way; without the shift they would meet the same phases."""
    import dataclasses

    import libsumo

    from drive_rl.traffic.sumo import EXTRA_TRAFFIC_S, SumoBackend

    arterial = load_scenario("sumo-arterial")
    assert arterial.sumo is not None
    slots = arterial.sumo.warmup_states
    same_start = [0, slots * EXTRA_TRAFFIC_S]  # slot 0, no extra traffic, both

    def phases(scenario, seeds):  # type: ignore[no-untyped-def]
        backend = SumoBackend(scenario)
        found = []
        try:
            for seed in seeds:
                backend.reset(seed)
                now = libsumo.simulation.getTime()
                found.append(
                    [
                        (
                            libsumo.trafficlight.getPhase(t),
                            libsumo.trafficlight.getNextSwitch(t) - now,
                        )
                        for t in sorted(libsumo.trafficlight.getIDList())
                    ]
                )
        finally:
            backend.close()
        return found

    shifted = phases(arterial, [*same_start, same_start[0]])
    assert shifted[0] != shifted[1] and shifted[0] == shifted[2]
    plain = dataclasses.replace(arterial.sumo, signal_shift=False)
    unshifted = phases(dataclasses.replace(arterial, sumo=plain), same_start)
    assert unshifted[0] == unshifted[1]
