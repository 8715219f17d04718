"""Imported first in the forkserver that starts the env workers, and nowhere else.

A batch scheduler's SIGTERM, or Ctrl-C in a terminal, reaches every process of the job. Only the
training process may act on it (finish the step, write a checkpoint, then close the workers).
One that reached the forkserver would kill it, and no more workers could start; one that reached
a worker while it was being forked and set up would kill that. So the pool starts the forkserver
with both signals blocked (``forkserver._start_forkserver``: a blocked signal waits, and the block
is kept across fork and exec), and this module, the forkserver's first import, ignores them, then
lifts the block, which discards one that arrived meanwhile. Every worker forked from the
forkserver then ignores them from its first instruction on.
"""

from __future__ import annotations

import signal

for _stop in (signal.SIGINT, signal.SIGTERM):
    signal.signal(_stop, signal.SIG_IGN)
signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
