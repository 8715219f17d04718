"""The per-decision shortcuts taken for speed give what the numpy calls they replace gave
(issue 29: the same episodes bit for bit), on the values they meet and at their edges."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drive_rl.env.driving_env import DrivingEnv
from drive_rl.env.ego_frame import EgoFrame
from drive_rl.env.observation import Neighbour, _neighbours, nearest_within


def _numpy_nearest(dx: list[float], dy: list[float], range_m: float) -> list[int]:
    """The observation's order before: numpy's distances, stably sorted, within the range."""
    distance = np.hypot(dx, dy).tolist()
    return sorted(
        [i for i, d in enumerate(distance) if math.isfinite(d) and d <= range_m],
        key=distance.__getitem__,
    )


def test_the_nearest_vehicles_are_in_numpys_order() -> None:
    """``math.hypot`` differs from ``np.hypot`` in the last bit for some pairs; the order and
    the range test must not: random neighbourhoods, exact ties (mirrored and rotated points),
    a vehicle exactly at the range, ones at the range's next doubles, NaN and infinities."""
    rng = np.random.default_rng(0)
    range_m = 100.0
    edges = [range_m, math.nextafter(range_m, 0.0), math.nextafter(range_m, math.inf)]
    for trial in range(3000):
        count = int(rng.integers(0, 30))
        dx = rng.normal(0.0, 60.0, count).tolist()
        dy = rng.normal(0.0, 8.0, count).tolist()
        if count > 3 and trial % 3 == 0:
            dx[1], dy[1] = dx[0], -dy[0]  # the same distance
            dx[2], dy[2] = -dy[0], dx[0]
        if count > 1 and trial % 5 == 0:
            dx[0], dy[0] = edges[trial % 3], 0.0
        if count > 1 and trial % 7 == 0:
            dx[-1] = (math.nan, math.inf, -math.inf)[trial % 3]
        assert nearest_within(dx, dy, range_m) == _numpy_nearest(dx, dy, range_m)
    # where the two hypots differ (0.3 % of random pairs): each alone, and two of them together
    a, b = rng.normal(0.0, 60.0, 20_000), rng.normal(0.0, 8.0, 20_000)
    differ = np.flatnonzero(np.hypot(a, b) != [math.hypot(x, y) for x, y in zip(a, b, strict=True)])
    assert differ.size > 0
    for i in differ[:200].tolist():
        x, y = float(a[i]), float(b[i])
        at_numpys = float(np.hypot(x, y))  # a range at numpy's distance: inside by numpy's
        assert nearest_within([x], [y], at_numpys) == [0]
        pairs = ([x, -x, y, 0.5 * x], [y, y, x, 0.5 * y])
        assert nearest_within(*pairs, range_m) == _numpy_nearest(*pairs, range_m)


@pytest.mark.parametrize("scenario", ["highway-shielded", "sumo-arterial"])
def test_the_step_infos_masks_are_shared_and_read_only(scenario: str) -> None:
    """The info's masks are one cached array per set of flags, handed out without a copy: read
    only, so no reader can change what the next steps hand out."""
    env = DrivingEnv(scenario)
    try:
        _obs, info = env.reset(seed=0)
        for _ in range(3):
            for key in ("action_mask", "maneuver_mask", "unsafe_mask"):
                mask = info[key]
                assert mask.dtype == bool and mask.shape == (5,)
                with pytest.raises(ValueError, match="read-only"):
                    mask[0] = not mask[0]
            offered = info["action_mask"]
            _obs, _r, _te, _tr, info = env.step(int(np.flatnonzero(offered)[0]))
    finally:
        env.close()


def _rounded_slots(
    frame: EgoFrame, ego_length_m: float, lane_width_m: float, range_m: float
) -> tuple[Neighbour | None, ...]:
    """The lane slots as ``_neighbours`` found them before: each lane by ``round()``."""
    slot_of = {-1.0: 0, 0.0: 2, 1.0: 4}
    best: list[tuple[float, float, float] | None] = [None] * 6
    columns = (frame.dx, frame.dy, frame.length_m, frame.forward_mps)
    for dx, dy, length, forward in zip(*columns, strict=True):
        offset = -dy / lane_width_m
        gap = abs(dx) - 0.5 * (length + ego_length_m)
        if not (math.isfinite(offset) and math.isfinite(gap) and gap < range_m):
            continue
        slot = slot_of.get(round(offset))
        if slot is None:
            continue
        if not dx > 0:
            slot += 1
        held = best[slot]
        if held is None or abs(dx) < held[0]:
            best[slot] = (abs(dx), gap, forward)
    return tuple(None if b is None else Neighbour(max(b[1], 0.0), b[2]) for b in best)


def test_the_lane_slots_are_the_rounded_lanes() -> None:
    """The slots beside the ego tell lanes apart by comparisons, not ``round()``: the same
    slots on random frames and on the offsets where rounding turns (+-0.5, +-1.5, half to
    even), their next doubles, NaN and infinities."""
    rng = np.random.default_rng(1)
    width = 4.0
    turns = [0.5, 1.5, 2.5]
    edges = [t * width for t in turns] + [-t * width for t in turns]
    edges += [math.nextafter(e, math.inf) for e in edges] + [
        math.nextafter(e, -math.inf) for e in edges
    ]
    odd = [math.nan, math.inf, -math.inf, 0.0, -0.0]
    for _ in range(3000):
        count = int(rng.integers(1, 25))
        dy = rng.normal(0.0, 6.0, count).tolist()
        for i in range(count):
            if rng.random() < 0.3:
                dy[i] = edges[int(rng.integers(len(edges)))]
            elif rng.random() < 0.05:
                dy[i] = odd[int(rng.integers(len(odd)))]
        dx = rng.normal(0.0, 60.0, count).tolist()
        lengths = rng.uniform(3.0, 12.0, count).tolist()
        forward = rng.uniform(0.0, 30.0, count).tolist()
        frame = EgoFrame(dx, dy, forward, [0.0] * count, forward, lengths, [1.0] * count,
                         [0.0] * count)  # fmt: skip
        assert _neighbours(frame, 5.0, width, 100.0) == _rounded_slots(frame, 5.0, width, 100.0)


def _walked_link_changes_s(
    phases: list[tuple[float, str]], current: int, index: int, state: str, switch_in_s: float
) -> tuple[float, float]:
    """``SumoBackend._link_changes_s``' walk as it was, phase by phase every decision."""
    red_in_s = 0.0 if state in "ru" else math.inf
    green_in_s = 0.0 if state in "gG" else math.inf
    until_s = switch_in_s
    for step in range(1, len(phases)):
        duration_s, states = phases[(current + step) % len(phases)]
        link = states[index] if index < len(states) else ""
        if link and link in "ru" and red_in_s == math.inf:
            red_in_s = until_s
        elif link and link in "gG" and green_in_s == math.inf:
            green_in_s = until_s
        if red_in_s != math.inf and green_in_s != math.inf:
            break
        until_s += duration_s
    return red_in_s, green_in_s


def test_the_signal_walk_kept_gives_the_walked_countdowns() -> None:
    """The walk through a signal's program is kept per (signal, phase, link, state) and only the
    sums are made again from the running phase's rest: the same red and green countdowns,
    bit for bit, as walking the phases every decision, on random programs (links that never
    turn red or green, states shorter than the link index), phases and rests. The program is
    a stand-in for libsumo's (its phases and the running phase), as SUMO's signals cannot be
    made to show every case."""
    from types import SimpleNamespace

    from drive_rl.traffic.sumo import SumoBackend

    rng = np.random.default_rng(2)
    backend = object.__new__(SumoBackend)
    backend._link_walks = {}
    running = [0]
    native = SimpleNamespace(trafficlight_getPhase=lambda _tls: running[0])
    ls = SimpleNamespace(libsumo=SimpleNamespace(_libsumo=native))

    def program() -> list[tuple[float, str]]:
        links = int(rng.integers(1, 6))
        return [
            (
                float(rng.choice([3.0, 4.5, 11.0, 34.0, 50.0, 0.1, 7.3])),
                "".join(rng.choice(list("rRuyYgGo"), int(rng.integers(1, links + 1)))),
            )
            for _ in range(int(rng.integers(1, 8)))
        ]

    programs = [program() for _ in range(40)]
    for turn in range(4000):
        if turn % 400 == 0:  # another program under a known signal's name (a map's, a switch)
            programs[0] = program()
        tls = int(rng.integers(len(programs)))
        phases = programs[tls]
        backend._program_phases = lambda _ls, _tls, phases=phases: phases  # type: ignore[method-assign]
        running[0] = int(rng.integers(len(phases)))
        index = int(rng.integers(6))
        state = str(rng.choice(list("ruyYgGo")))
        switch_in_s = float(rng.uniform(0.0, 60.0))
        signal = (f"tls{tls}", index, 50.0, state)
        got = backend._link_changes_s(ls, signal, switch_in_s)
        assert got == _walked_link_changes_s(phases, running[0], index, state, switch_in_s)
