"""``[observation] trap_inputs``: the slow-leader trap as inputs, on the real highway-env; off by
default (every layout as before), and a checkpoint refuses a scenario that differs in it."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
from conftest import eval_refused_with_observation, place_in_the_trap

from drive_rl.env.driving_env import DrivingEnv
from drive_rl.env.observation import TRAP_FEATURES, observation_size, observe
from drive_rl.traffic.scenario import load_scenario
from drive_rl.types import Maneuver


def _with_trap_inputs(tmp_path: Path, name: str) -> Path:
    text = load_scenario(name).path.read_text()
    out = tmp_path / f"{name}-trap.toml"
    out.write_text(
        text.replace(f'name = "{name}"', f'name = "{name}-trap"').replace(
            "range_m = 100.0", "range_m = 100.0\ntrap_inputs = true"
        )
    )
    return out


def test_off_by_default_and_appended_after_everything_else(tmp_path: Path) -> None:
    """The same seed and maneuvers: the default observation is the first part of the one with
    trap inputs, bit for bit, and the trap block is the 4 entries after it."""
    plain, trap = DrivingEnv("highway"), DrivingEnv(str(_with_trap_inputs(tmp_path, "highway")))
    assert not plain.scenario.observation.trap_inputs
    assert trap.observation_space.shape == (plain.observation_space.shape[0] + TRAP_FEATURES,)
    try:
        a, _ = plain.reset(seed=5)
        b, _ = trap.reset(seed=5)
        for maneuver in [Maneuver.FASTER] * 4 + [Maneuver.IDLE] * 6:
            np.testing.assert_array_equal(a, b[: a.shape[0]])
            assert trap.observation_space.contains(b)
            a, *_ = plain.step(int(maneuver))
            b, *_ = trap.step(int(maneuver))
    finally:
        plain.close()
        trap.close()


def _trap_on_highway_env(column: bool) -> Any:
    """Real highway-env (highway-teacher's road): the ego at its lowest target speed (20 m/s) in
    the right lane, a 17 m/s leader 30 m ahead (25 m bumper to bumper); the middle lane free, or
    (``column``) a car at 23 m/s in it 8 m behind the ego. The snapshot."""
    from drive_rl.traffic.highway import HighwayBackend

    backend = HighwayBackend(load_scenario("highway-teacher"))
    try:
        backend.reset(seed=0)
        place_in_the_trap(
            backend, lambda car: [car(2, 130.0, 17.0), *([car(1, 92.0, 23.0)] if column else [])]
        )
        return backend._snapshot(lane_changed=False)
    finally:
        backend.close()


def test_the_trap_block_reads_the_trap_on_highway_env() -> None:
    config = dataclasses.replace(load_scenario("highway-teacher").observation, trap_inputs=True)
    assert observation_size(config) == observation_size(load_scenario("highway").observation) + 4
    open_ = _trap_on_highway_env(column=False)
    assert open_.lowest_speed_mps == 20.0
    gap = 30.0 - 5.0  # highway-env's cars are 5 m long
    np.testing.assert_allclose(
        observe(open_, config)[-4:], [3.0 / 40.0, gap / 3.0 / 10.0, 1.0, 0.0], rtol=1e-5
    )  # 3 m/s slower, closing in 8.3 s at 20 m/s; the middle lane open, no lane to the right
    closed = observe(_trap_on_highway_env(column=True), config)[-4:]
    np.testing.assert_allclose(closed, [3.0 / 40.0, gap / 3.0 / 10.0, 0.0, 0.0], rtol=1e-5)
    # the same snapshot with no lowest speed (SUMO's 0): no trap
    free = dataclasses.replace(open_, lowest_speed_mps=0.0)
    np.testing.assert_allclose(observe(free, config)[-4:], [0.0, 1.0, 1.0, 0.0])


def test_eval_refuses_a_scenario_that_differs_in_trap_inputs(
    trained_run: tuple[Path, Path], tmp_path: Path
) -> None:
    """The checkpoint trained without trap inputs, a scenario with them: refused in one line
    naming the key (the existing observation check covers it)."""
    err = eval_refused_with_observation(trained_run, tmp_path, "trap_inputs = true")
    assert f"observation.trap_inputs: True here, False in {trained_run[0]}" in err, err
