"""Write a copy of a DQN checkpoint that acts with its target network.

With ``tau < 1`` the target network is a Polyak average of the online one (an exponential moving
average over about 1 / tau gradient steps), so acting with it smooths the online network's
step-to-step wander, as weight averaging does for other networks. The copy is an ordinary
checkpoint (``drive-rl eval OUT``); only its online network differs.

    python tools/target_net_policy.py RUN/checkpoints/step-N.pt OUT.pt
"""

from __future__ import annotations

import argparse
import pickle
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("out", type=Path)
    args = parser.parse_args(argv)
    import torch

    try:
        state = torch.load(args.checkpoint, weights_only=True)
    except pickle.UnpicklingError:
        print(f"target_net_policy: {args.checkpoint} is not a drive-rl checkpoint", file=sys.stderr)
        return 1
    except Exception as exc:  # unreadable, or not a torch file: torch raises several kinds
        first_line = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f"target_net_policy: cannot read {args.checkpoint}: {first_line}", file=sys.stderr)
        return 1
    if (
        not isinstance(state, dict)
        or state.get("agent") != "dqn"
        or "q_target" not in state.get("agent_state", {})
    ):
        print(f"target_net_policy: {args.checkpoint} is not a DQN checkpoint", file=sys.stderr)
        return 1
    agent_state = state["agent_state"]
    agent_state["q"] = {k: v.clone() for k, v in agent_state["q_target"].items()}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_name(args.out.name + ".tmp")
    torch.save(state, tmp)
    tmp.replace(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
