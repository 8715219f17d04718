"""Numbers several layers share, each said once (stdlib only: the command line imports it).

Seeds fit numpy's and torch's 32-bit seeding; every env is a worker process, so their count has
a ceiling; a run stopped by a signal exits as shells expect of SIGINT.
"""

from __future__ import annotations

SEED_MAX = 2**32 - 1
"""Seeds are 0 .. 2^32 - 1 (numpy's ``SeedSequence`` words, ``torch.manual_seed``)."""
ENVS_MAX = 512
"""The most envs a run may have, even with ``--force-envs`` (each a worker process)."""
EXIT_USER_ERROR = 2
"""The exit code of a command that stopped on a user's mistake (or a lost cluster): one line."""
EXIT_INTERRUPTED = 130
"""The exit code of a command stopped by Ctrl-C or SIGTERM after a clean stop (128 + SIGINT)."""
DEFAULT_TRAIN_STEPS = 20_000
"""Decisions ``drive-rl train`` trains for when ``--steps`` is not given."""
