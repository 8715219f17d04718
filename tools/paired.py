"""Two sides of a benchmark taking turns (``bench_sumo.py``, ``bench_sumo_resets.py``).

Each side is a fresh process (libsumo runs one simulation per process) that reads a request per
line on stdin and answers each with one line on stdout (``answer``); the parent asks them in
turn (``ask``), so what else runs on the machine hits both sides alike, at the scale of a turn.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from typing import Any

_ANSWER = "answer "  # an answer line starts with it (libsumo's first import prints a note)


def answer(value: Any) -> None:
    """In a side: answer the request just read."""
    print(_ANSWER + json.dumps(value), flush=True)


def ask(side: subprocess.Popen, line: str | None) -> Any:
    """In the parent: send ``side`` one request (``None``: the end of its input) and return its
    answer; exits naming the side's status if it ended instead."""
    assert side.stdin is not None and side.stdout is not None
    if line is None:
        side.stdin.close()
    else:
        side.stdin.write(line + "\n")
        side.stdin.flush()
    while True:
        reply = side.stdout.readline()
        if not reply:
            sys.exit(f"a side of the paired benchmark ended early (exit {side.wait()})")
        if reply.startswith(_ANSWER):
            return json.loads(reply[len(_ANSWER) :])


def cpu_s(pid: int) -> float:
    """A process's CPU seconds so far, user + system (``/proc/<pid>/stat``; Linux): what it ran,
    not how long it waited for a core (steadier than wall time under load, not independent of
    it: the same work's CPU moves 20-60 % at load 6, with caches and cores shared)."""
    with open(f"/proc/{pid}/stat") as stat:
        fields = stat.read().rpartition(")")[2].split()  # after the command's name
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
