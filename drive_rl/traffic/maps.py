"""Which map an episode drives on: a pure function of the scenario and the episode's reset seed.

- A plain scenario is its own map.
- A mix (``[mix]``, or ``--scenario a,b``) plays one member per episode, drawn by the members'
  weights from a generator seeded with the episode seed.
- A generated family (``[sumo.generate]``) drives on map seed ``seed % maps`` for a training
  episode (reset seeds from ``TRAIN_SEED_BASE`` = 2^31 on, see ``training/seeds.py``) and on
  ``HELD_OUT_MAP_SEED + seed % held_out_maps`` for an evaluation episode (seeds below 2^31): the
  training maps (below 2^20) and the held-out maps never meet.

So an episode is reproducible from its seed alone, whichever worker plays it and whatever it
played before: what ``--resume`` and the replay of a lost worker rely on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drive_rl.config import HELD_OUT_MAP_SEED, TRAIN_SEED_BASE, Scenario


@dataclass(frozen=True)
class EpisodeMap:
    """The plain scenario one episode drives on, and the generated map seed if any."""

    scenario: Scenario
    map_seed: int | None = None


def has_maps(scenario: Scenario) -> bool:
    """Whether episodes of this scenario may drive on different maps (a mix, a generated one)."""
    return bool(scenario.mix) or is_generated(scenario)


def is_generated(scenario: Scenario) -> bool:
    return scenario.sumo is not None and scenario.sumo.generate is not None


def member_for(scenario: Scenario, seed: int) -> Scenario:
    """The member of a mix an episode of this seed plays (the scenario itself if not a mix)."""
    if not scenario.mix:
        return scenario
    weights = np.array([member.weight for member in scenario.mix], dtype=np.float64)
    draw = np.random.SeedSequence([seed, 0x6D6978]).generate_state(2)  # "mix"
    uniform = (int(draw[0]) * 2**32 + int(draw[1])) / 2**64
    cumulative = np.cumsum(weights / weights.sum())
    index = min(int(np.searchsorted(cumulative, uniform, side="right")), len(weights) - 1)
    return scenario.mix[index].scenario


def map_seed_for(scenario: Scenario, seed: int) -> int:
    """The generated map of an episode with this reset seed (training or held-out, see above)."""
    assert scenario.sumo is not None and scenario.sumo.generate is not None
    generate = scenario.sumo.generate
    if seed >= TRAIN_SEED_BASE:
        return seed % generate.maps
    return HELD_OUT_MAP_SEED + seed % generate.held_out_maps


def episode_map(scenario: Scenario, seed: int) -> EpisodeMap:
    """The plain scenario an episode with this reset seed drives on (a generated map is built
    and checked on first use; see ``traffic/generated.py``)."""
    member = member_for(scenario, seed)
    if not is_generated(member):
        return EpisodeMap(member)
    from drive_rl.traffic.generated import map_scenario

    map_seed = map_seed_for(member, seed)
    return EpisodeMap(map_scenario(member, map_seed), map_seed)
