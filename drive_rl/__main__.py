"""``python -m drive_rl`` is the ``drive-rl`` command."""

from drive_rl.cli import run

run()
