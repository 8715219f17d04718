"""DrivingEnv: a gymnasium environment over any :class:`TrafficBackend`.

The backend only simulates; observation, reward and termination are computed here from its
snapshots, the same way for highway-env and SUMO.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from drive_rl.config import Scenario
from drive_rl.env.command import IntentLatch, acceleration_limit, command_space, read_command
from drive_rl.env.metrics import time_to_collision_s
from drive_rl.env.observation import observation_size, observe, vehicle_rows
from drive_rl.env.outcomes import (
    NOT_INFRACTIONS,
    Outcome,
    StallClock,
    ends_episode,
    episode_success,
    infractions,
)
from drive_rl.env.reward import TERMS, reward_terms, weighed_reward
from drive_rl.env.safety import available_flags, fallback, safe_maneuvers
from drive_rl.env.teacher import intervene_probability, split_seed
from drive_rl.spaces import ObservationBox
from drive_rl.traffic.maps import EpisodeMap, episode_map, has_maps
from drive_rl.traffic.scenario import load_scenario
from drive_rl.types import N_MANEUVERS, Maneuver, RoadGeometry, TrafficBackend, TrafficSnapshot

_MANEUVERS = tuple(Maneuver)
_ALL, _NONE = (True,) * N_MANEUVERS, (False,) * N_MANEUVERS


def _failing(available: tuple[bool, ...], safe: tuple[bool, ...]) -> tuple[bool, ...]:
    """The available maneuvers that fail the shield (``available & ~safe``), made once per pair."""
    found = _FAILING.get((available, safe))
    if found is None:
        found = _FAILING[(available, safe)] = tuple(
            a and not s for a, s in zip(available, safe, strict=True)
        )
    return found


_FAILING: dict[tuple[tuple[bool, ...], tuple[bool, ...]], tuple[bool, ...]] = {}


def _array(flags: tuple[bool, ...]) -> np.ndarray:
    """``flags`` as a (5,) bool array, made once per tuple and read-only: the step infos hand
    out this one array (a write into it raises; ``.copy()`` for one to change). Three copies a
    decision were three numpy calls, each 10-15 us right after SUMO's steps
    (docs/benchmarks.md), for arrays that every reader only reads or copies."""
    found = _ARRAYS.get(flags)
    if found is None:
        found = _ARRAYS[flags] = np.array(flags, dtype=bool)
        found.flags.writeable = False
    return found


_ARRAYS: dict[tuple[bool, ...], np.ndarray] = {}
_NO_MASK = np.zeros(0, bool)  # a continuous command's action mask (read-only, as the others)
_NO_MASK.flags.writeable = False


def _maneuver(index: int) -> Maneuver:
    """``Maneuver(index)`` without the enum's call cost (an unknown index still raises)."""
    return _MANEUVERS[index] if 0 <= index < N_MANEUVERS else Maneuver(index)


def env_spaces(scenario: Scenario) -> tuple[ObservationBox, gym.spaces.Space]:
    """The observation and action spaces of a ``DrivingEnv`` on ``scenario``; the observation
    space says where its per-vehicle rows are (``spaces.VehicleRows``). The action: five
    maneuvers, or with ``[action] kind = "continuous"`` a command Box (``env/command.py``)."""
    config = scenario.observation
    box = ObservationBox(observation_size(config), vehicle_rows(config))
    if scenario.action.continuous:
        return box, command_space(scenario.action)
    return box, gym.spaces.Discrete(N_MANEUVERS)


class DrivingEnv(gym.Env[np.ndarray, Any]):
    """Pick one :class:`Maneuver` per decision period (or a continuous command,
    ``env/command.py``); see ``env/observation.py`` for the observation's layout."""

    metadata = {"render_modes": []}  # noqa: RUF012  (gymnasium declares it an instance variable)

    def __init__(
        self,
        scenario: str | Scenario = "highway",
        backend: TrafficBackend | None = None,
        ego_driver: str = "policy",
    ) -> None:
        """``ego_driver="simulator"``: the simulator's own driver model drives the ego and actions
        are ignored (the ``rule`` baseline); ``backend`` injects a ready backend (tests)."""
        self.scenario = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        self.ego_driver = ego_driver
        # A mix or a generated family drives each episode on the map its reset seed picks
        # (traffic/maps.py); the backends are built on first use and kept: one SUMO backend
        # whose simulation is reloaded with the next map (libsumo runs one per process), one
        # highway-env backend per scenario.
        self.has_maps = backend is None and has_maps(self.scenario)
        self._backends: dict[str, TrafficBackend] = {}
        self.episode_scenario = self.scenario
        """The plain scenario of this episode: its reward, outcomes and shield settings apply."""
        self.map_seed: int | None = None
        self._road_sent: tuple[str, int | None] | None = None  # the map whose road an info carried
        """The generated map of this episode, if any."""
        if backend is None and not self.has_maps:
            from drive_rl.traffic.factory import make_backend

            backend = make_backend(self.scenario, ego_driver)
        self.backend: TrafficBackend | None = backend
        self.observation_space, self.action_space = env_spaces(self.scenario)
        self._snapshot: TrafficSnapshot | None = None
        # (5,) tuples of bools: read maneuver by maneuver, made arrays only for the info
        self._mask = _ALL  # the maneuvers offered in the last info
        self._safe = self._mask  # those of them that pass the shield (all, without one)
        self._unsafe = _NONE  # those available that fail it (none, without one)
        self._intervening = self.scenario.safety.intervenes  # the shield acts at this step
        # the episode scenario's properties each decision reads, read at each reset (a
        # property's call, and max_decisions' max() and round(), every decision cost more)
        self._max_decisions = self.scenario.episode.max_decisions
        self._intervenes = self._intervening
        self._episode_continuous = self._continuous = self.scenario.action.continuous
        self._intervene_p = 1.0  # how likely it is to, at each step of this episode
        self._teacher_rng = np.random.default_rng(0)
        self._decisions = 0
        self._snapshot_in_infos = True
        self._stall_clock = StallClock(self.scenario.outcomes)
        self._infraction_steps = 0  # steps of this episode with an infraction (not a collision)
        self._latch = IntentLatch()  # the continuous command's lane-change hysteresis

    @property
    def _info_snapshot(self) -> bool:
        """Whether this episode's step infos carry the snapshot (a recorder draws them)."""
        return self._snapshot_in_infos

    @_info_snapshot.setter
    def _info_snapshot(self, wanted: bool) -> None:
        # (a pool may ask for them mid-episode: a restarted worker's replayed episode)
        self._snapshot_in_infos = wanted
        if self.backend is not None:
            self.backend.drawn_steps = wanted

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """``options={"info_snapshot": False}``: step infos of this episode leave out the
        ``snapshot`` (the reset info keeps it), which is what a worker process would otherwise
        pickle for the parent on every decision; the pool asks for it only where a recorder
        keeps the episode.

        A training seed may carry the stage of a fading shield (``env/teacher.py``): it is
        stripped here, so the traffic is the seed's whatever the stage."""
        stage = None
        if seed is not None:
            seed, stage = split_seed(seed)
        super().reset(seed=seed)
        self._info_snapshot = bool((options or {}).get("info_snapshot", True))
        if self.has_maps:
            # the map is the seed's (a reset without one counts as a training episode)
            map_from = seed if seed is not None else int(self.np_random.integers(2**31, 2**32))
            self._drive_on(episode_map(self.scenario, map_from))
        assert self.backend is not None
        episode = self.episode_scenario
        self._max_decisions = episode.episode.max_decisions
        self._intervenes = episode.safety.intervenes
        self._episode_continuous = episode.action.continuous
        # The backend's seed comes from the env's generator: reset(seed=s) pins the episode,
        # and later resets without a seed continue deterministically from it.
        backend_seed = int(self.np_random.integers(2**31 - 1))
        self._intervene_p = intervene_probability(self.episode_scenario.safety, stage)
        # Whether the fading shield intervenes at each step: drawn from the episode's own
        # generator (never from np_random, whose draws pick the next episodes' traffic).
        self._teacher_rng = np.random.default_rng([backend_seed, 0x7EAC4E])
        self.backend.drawn_steps = self._info_snapshot  # no step info carries a snapshot
        self._snapshot = self.backend.reset(backend_seed)
        self._decisions = 0
        self._stall_clock.reset(self._snapshot)
        self._infraction_steps = 0
        self._latch = IntentLatch()
        terms = dict.fromkeys(TERMS, 0.0)
        info = self._info(self._snapshot, terms, with_snapshot=True)
        info["outcome"], info["infractions"] = None, []
        if self.has_maps:
            info["map"] = self.episode_scenario.name
            info["map_seed"] = self.map_seed
            drawn = (self.episode_scenario.name, self.map_seed)
            if self._info_snapshot and drawn != self._road_sent:
                # a kept episode (one a recorder draws) on another map than the road sent last:
                # its road travels with the reset info (the pool's road of this env is that
                # of the map it was on when first asked)
                info["road"], self._road_sent = self.road(), drawn
        return self._observe(), info

    def _drive_on(self, episode: EpisodeMap) -> None:
        """Make the backend of this episode's map the current one."""
        from drive_rl.traffic.factory import make_backend

        scenario = episode.scenario
        key = "sumo" if scenario.backend == "sumo" else str(scenario.path)
        backend = self._backends.get(key)
        if backend is None:
            backend = self._backends[key] = make_backend(scenario, self.ego_driver)
        elif scenario.backend == "sumo":
            from drive_rl.traffic.sumo import SumoBackend

            assert isinstance(backend, SumoBackend)
            backend.use_scenario(scenario)
        if scenario is not self.episode_scenario:
            self._stall_clock = StallClock(scenario.outcomes)
        self.backend, self.episode_scenario, self.map_seed = backend, scenario, episode.map_seed

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._snapshot is None:
            raise RuntimeError("call reset() before step()")
        previous = self._snapshot
        assert self.backend is not None
        scenario = self.episode_scenario
        safety = scenario.safety
        active = self._intervening  # drawn with the last info, for this pick
        command: list[float] | None = None
        if self._episode_continuous:
            maneuver, acceleration, shielded, unsafe_pick = self._command(
                action, previous, scenario, active
            )
            command = [acceleration, float(np.asarray(action, np.float64).reshape(-1)[1])]
            snapshot = self.backend.step(maneuver, acceleration_mps2=acceleration)
        else:
            maneuver = _maneuver(int(action))
            # The shield replaces a maneuver that fails its checks (picked by a policy that
            # ignores masks, or offered in the mask when the shield only intervenes:
            # ``safety.mask`` off); a shield that only judges (``safety.intervene`` off, or a
            # fading teacher's step off) replaces nothing.
            shielded = active and not self._safe[maneuver]
            unsafe_pick = bool(self._unsafe[maneuver])  # available, and fails the checks
            if shielded:
                maneuver = fallback(self._safe)
            snapshot = self.backend.step(maneuver)
        self._snapshot = snapshot
        self._decisions += 1
        found = infractions(snapshot, stalled=self._stall_clock.stalled(snapshot))
        config = scenario.reward
        terms = reward_terms(snapshot, previous, scenario.episode.decision_period_s, config)
        terms["infraction"] = float(any(o not in NOT_INFRACTIONS for o in found)) if found else 0.0
        self._infraction_steps += int(terms["infraction"])
        # the total and the terms as the scenario weighs them (recordings; a new dict each call)
        reward, weighted = weighed_reward(terms, config, on_road=not snapshot.off_road)
        if shielded:
            reward -= safety.intervention_penalty
        outcome = (
            next((o for o in found if ends_episode(o, scenario.outcomes)), None) if found else None
        )
        if outcome is None and snapshot.route_finished:
            outcome = Outcome.ROUTE_COMPLETED
        terminated = outcome is not None
        truncated = not terminated and self._decisions >= self._max_decisions
        if truncated:
            outcome = Outcome.TIME_LIMIT
        info = self._info(snapshot, terms, with_snapshot=self._info_snapshot)
        info["outcome"] = None if outcome is None else outcome.value  # set on the last step only
        info["infractions"] = [o.value for o in found] if found else []  # ending it or not
        if outcome is not None:
            info["success"] = episode_success(
                outcome, snapshot.distance_m, self._infraction_steps, scenario.outcomes
            )
        info["maneuver"] = int(maneuver)  # what was carried out
        info["shield_intervened"] = shielded
        info["shield_active"] = active  # it could intervene at this pick (a teacher may not)
        weighted["shield"] = -safety.intervention_penalty if shielded else 0.0
        info["rewards_weighted"] = weighted
        info["unsafe_pick"] = unsafe_pick  # the pick failed the checks, replaced or not
        if command is not None:
            info["command"] = command  # the (acceleration [m/s2], intent) carried out
        return self._observe(), reward, terminated, truncated, info

    def _command(
        self, action: Any, previous: TrafficSnapshot, scenario: Scenario, active: bool
    ) -> tuple[Maneuver, float, bool, bool]:
        """A continuous command as (lateral maneuver, acceleration [m/s2], whether the shield
        changed it, whether it failed the shield's checks): the lane change only where armed
        and offered (``env/command.py``), the acceleration clipped by the shield (where it
        acts at this step: ``active``) to what keeps the gap and the stop line."""
        config = scenario.action
        acceleration, intent = read_command(action, config, scenario.name)
        safety = scenario.safety
        mask, failing = self._mask, self._unsafe
        allowed = tuple(s and m for s, m in zip(self._safe, mask, strict=True)) if active else mask
        offered = tuple(m or u for m, u in zip(mask, failing, strict=True))
        wanted = IntentLatch(self._latch.armed).lateral(intent, config, offered)
        maneuver = self._latch.lateral(intent, config, allowed)
        unsafe_lateral = wanted != maneuver and bool(self._unsafe[wanted])
        unsafe_speed = False
        if safety.shield:
            period_s = scenario.episode.decision_period_s
            limit = acceleration_limit(previous, safety, scenario.observation, config, period_s)
            unsafe_speed = acceleration > limit
            if unsafe_speed and active:
                acceleration = limit
        unsafe = unsafe_lateral or unsafe_speed
        return maneuver, acceleration, unsafe and active, unsafe

    def close(self) -> None:
        backends = {id(b): b for b in (self.backend, *self._backends.values()) if b is not None}
        for backend in backends.values():
            backend.close()

    def road(self) -> RoadGeometry:
        """Static lane polylines for drawing (valid after the first reset; with maps, those of
        the current episode's)."""
        if self.backend is None:
            raise RuntimeError("call reset() before road(): the map is the episode's")
        return self.backend.road()

    def _observe(self) -> np.ndarray:
        assert self._snapshot is not None
        return observe(self._snapshot, self.scenario.observation)

    def _info(
        self, snapshot: TrafficSnapshot, terms: dict[str, float], *, with_snapshot: bool
    ) -> dict[str, Any]:
        safety = self.episode_scenario.safety
        available = available_flags(snapshot.available)
        self._safe = (
            safe_maneuvers(snapshot, safety, self.scenario.observation)
            if safety.shield
            else available
        )
        # The next pick's shield: a fading teacher intervenes with the episode's probability.
        self._intervening = self._intervenes and (
            self._intervene_p >= 1.0 or self._teacher_rng.random() < self._intervene_p
        )
        self._mask = self._safe if safety.mask and self._intervening else available
        self._unsafe = _failing(available, self._safe)
        mask = _array(self._mask)
        info = {
            "speed_mps": snapshot.ego.speed_mps,
            "lane_index": snapshot.ego.lane_index,
            "crashed": snapshot.crashed,
            "off_road": snapshot.off_road,
            "route_finished": snapshot.route_finished,
            "ran_red_light": snapshot.ran_red_light,
            "emergency_brake": snapshot.emergency_brake,
            "route_length_m": snapshot.route_length_m,
            "lane_changed": snapshot.lane_changed,
            "distance_m": snapshot.distance_m,
            "speed_limit_mps": snapshot.speed_limit_mps,
            "acceleration_mps2": snapshot.ego.acceleration_mps2,
            "time_to_collision_s": time_to_collision_s(snapshot),
            "time_s": snapshot.time_s,
            # the policy's mask: none for a continuous command (its env keeps it to what is
            # offered); the maneuvers offered stay in ``maneuver_mask`` for recordings
            "action_mask": _NO_MASK if self._continuous else mask,
            "maneuver_mask": mask,
            "rewards": terms,
        }
        if safety.shield:
            # what the shield judged unsafe, for a learner that is to respect it where no shield
            # is (DQN's ``shield_margin``, PPO's ``shield_coef``): available maneuvers that
            # fail its checks, whether the shield masks or replaces them or only judges
            info["unsafe_mask"] = _array(self._unsafe)
        if with_snapshot:
            info["snapshot"] = snapshot
        return info
