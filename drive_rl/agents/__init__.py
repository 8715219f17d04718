"""Agents: DQN, actor-critic, baselines. numpy + torch + gymnasium.spaces only: no env, no sim."""
