"""Does libsumo's ``simulation.loadState`` into the running simulation give the same traffic as
drive-rl's reset (``simulation.load`` with the episode's seed and ``--load-state``)? No:

    .venv/bin/python tools/check_sumo_loadstate.py [--scenario sumo-grid] [--seeds 5 9 77]

``loadState`` skips the network's re-parse (about half of a reset), but SUMO's random streams are
not reseeded by it: a saved state holds only their draw counts. So the state file is given the
streams as a reload with the episode's seed starts them (std::mt19937 seeded as SUMO's
``NLBuilder::initRandomness``: the seed for the global streams, seed + i for the 64 lane streams;
a count of at least 1000000 makes SUMO read a full state). Printed, per seed, the first SUMO
step at which any vehicle's position, speed or lane differs from the reload's:

1. a reload with ``--load-state`` of that file: never (the streams are modelled right);
2. ``loadState`` of it into the running simulation;
3. ``loadState`` of it right after a reload without state (no vehicles yet).

Not a test: a record of why drive-rl's reset still reloads (docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

STEPS = 600
LANE_STREAMS = 64  # SUMO's --thread-rngs default


def _stream(seed: int) -> str:
    import numpy as np

    generator = np.random.MT19937(0)
    generator._legacy_seeding(seed & 0xFFFFFFFF)  # init_genrand(seed), as std::mt19937(seed)
    state = generator.state["state"]
    return "1000000 " + " ".join(str(int(k)) for k in state["key"]) + f" {int(state['pos'])}"


def _with_streams(state_xml: str, seed: int) -> str:
    names = ("default", "routeHandler", "insertionControl", "device", "device.btreceiver")
    names += ("driverState", "device.toc")
    attrs = " ".join(f'{name}="{_stream(seed)}"' for name in names)
    lanes = "".join(
        f'<rngLane index="{i}" state="{_stream(seed + i)}"/>' for i in range(LANE_STREAMS)
    )
    head = re.search(r"<snapshot[^>]*>", state_xml)
    assert head is not None and "<rngState" not in state_xml
    return f"{state_xml[: head.end()]}<rngState {attrs}>{lanes}</rngState>{state_xml[head.end() :]}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="sumo-grid")
    parser.add_argument("--seeds", type=int, nargs="+", default=[5, 9, 77])
    args = parser.parse_args()

    from drive_rl.traffic.scenario import load_scenario
    from drive_rl.traffic.sumo import _libsumo
    from drive_rl.traffic.sumo_files import prepare

    ls = _libsumo()
    scenario = load_scenario(args.scenario)
    section = scenario.sumo
    assert section is not None
    inputs = prepare(scenario)

    def sumo_args(seed: int) -> list[str]:
        return inputs.sumo_args(seed, section.step_length_s)

    def trace() -> list[tuple]:
        steps = []
        for _ in range(STEPS):
            ls.simulation.step()
            vehicle = ls.vehicle
            steps.append(
                tuple(
                    (v, vehicle.getPosition(v), vehicle.getSpeed(v), vehicle.getLaneID(v))
                    for v in sorted(vehicle.getIDList())
                )
            )
        return steps

    def first_difference(reference: list[tuple], other: list[tuple]) -> str:
        for step, (a, b) in enumerate(zip(reference, other, strict=True)):
            if a != b:
                return f"differs from step {step}"
        return f"the same for {STEPS} steps"

    with tempfile.TemporaryDirectory(prefix="drive-rl-loadstate-") as tmp:
        warmup, injected = str(Path(tmp) / "warmup.xml"), str(Path(tmp) / "streams.xml")
        ls.start(sumo_args(0))
        ls.simulation.step(inputs.begin_s + section.warmup_s)
        ls.simulation.saveState(warmup)
        for seed in args.seeds:
            ls.simulation.load([*sumo_args(seed)[1:], "--load-state", warmup])
            reference = trace()
            Path(injected).write_text(_with_streams(Path(warmup).read_text(), seed))
            ls.simulation.load([*sumo_args(seed)[1:], "--load-state", injected])
            reload = first_difference(reference, trace())
            ls.simulation.loadState(injected)
            running = first_difference(reference, trace())
            ls.simulation.load(sumo_args(seed)[1:])
            ls.simulation.loadState(injected)
            fresh = first_difference(reference, trace())
            print(
                f"seed {seed}: reload with the streams {reload}; loadState into the running "
                f"simulation {running}; loadState after an empty reload {fresh}"
            )
        ls.close()


if __name__ == "__main__":
    main()
