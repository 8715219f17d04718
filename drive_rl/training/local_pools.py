"""The local pools (the default ``PoolMaker``): envs in worker processes on this machine, or
in this process, split into the groups of the agent's schedule plan."""

from __future__ import annotations

from drive_rl.config import Scenario
from drive_rl.training.forkserver import uses_workers
from drive_rl.training.plan import schedule_plan
from drive_rl.training.pool import EnvPool
from drive_rl.training.pool_interface import Pool


def training_pool(scenario: Scenario, n_envs: int, agent: object) -> EnvPool:
    """The local pool training ``agent`` (an instance or its class) uses, in the groups of its
    schedule plan (``plan.schedule_plan``)."""
    plan = schedule_plan(agent, n_envs, uses_workers(scenario, n_envs))
    return EnvPool(scenario, n_envs, groups=plan.groups)


class LocalEnvs:
    """The default ``pool_interface.PoolMaker``: local pools (``pool.EnvPool``)."""

    def training_pool(self, scenario: Scenario, n_envs: int, agent: object) -> Pool:
        return training_pool(scenario, n_envs, agent)

    def pool(self, scenario: Scenario, n_envs: int) -> Pool:
        return EnvPool(scenario, n_envs)
