"""``python -m drive_rl`` is the ``drive-rl`` command."""

import sys

from drive_rl.cli import main

sys.exit(main())
