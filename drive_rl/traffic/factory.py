"""Build the backend a scenario names; simulators are imported only here, on demand."""

from __future__ import annotations

from drive_rl.config import Scenario
from drive_rl.types import TrafficBackend


def worker_preload(backend: str) -> list[str]:
    """Modules a worker of this backend imports, safe to import once in a process that then
    forks workers (no simulation starts at import). libsumo is left out: whether a forked
    libsumo is sound is untested, so SUMO workers import it themselves."""
    if backend == "highway":
        return ["drive_rl.traffic.highway", "highway_env"]
    return []


def make_backend(scenario: Scenario, ego_driver: str = "policy") -> TrafficBackend:
    """``ego_driver="simulator"`` lets the simulator's own driver model drive the ego: IDM + MOBIL
    in highway-env, SUMO's car-following and lane-change models in SUMO (the ``rule`` baseline);
    the maneuvers passed to ``step`` are then ignored."""
    if scenario.backend == "highway":
        from drive_rl.traffic.highway import HighwayBackend

        return HighwayBackend(scenario, ego_driver)
    if scenario.backend == "sumo":
        from drive_rl.traffic.sumo import SumoBackend

        return SumoBackend(scenario, ego_driver)
    raise ValueError(f"unknown backend {scenario.backend!r}")  # the loader already refused it
