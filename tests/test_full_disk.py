"""Outputs written onto a full disk, through the real CLI in a subprocess: one line naming the
file, exit code 2, and no empty, torn or temp file left where the output was meant to go (a
rerun would refuse an existing --json, and a torn .rrd does not open).

The full disk is a tiny tmpfs mounted in a user and mount namespace of the test's own
(``unshare -rm``: no root needed, gone when the command ends), filled before the command runs;
what is left on it is listed inside the namespace. Before: ``eval --json`` on a full disk left
an empty JSON file and a traceback; ``eval --record`` and ``replay --save`` a traceback, and
``--save`` its temp file.
"""

from __future__ import annotations

import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest


def _namespaces_work(folder: Path) -> bool:
    if shutil.which("unshare") is None:
        return False
    probe = f"mount -t tmpfs -o size=64k tmpfs {shlex.quote(str(folder))}"
    done = subprocess.run(["unshare", "-rm", "sh", "-c", probe], capture_output=True, check=False)
    return done.returncode == 0


def _on_a_full_disk(tmp_path: Path, *args: str) -> tuple[int, list[str], list[str]]:
    """``drive-rl ARGS`` (``{disk}`` in them: the full tmpfs); its exit code, its stderr lines
    and the names left on the disk besides the filler."""
    disk = tmp_path / "disk"
    disk.mkdir()
    if not _namespaces_work(disk):
        pytest.skip("no unprivileged user + mount namespaces here (unshare -rm)")
    command = shlex.join([sys.executable, "-m", "drive_rl", *(a.format(disk=disk) for a in args)])
    quoted = shlex.quote(str(disk))
    script = (
        f"mount -t tmpfs -o size=64k tmpfs {quoted} || exit 99\n"
        f"head -c 1m /dev/zero > {quoted}/filler 2>/dev/null\n"  # until ENOSPC
        f"{command}\ncode=$?\n"
        f"echo '--- left:' >&2; ls -A {quoted} >&2\nexit $code\n"
    )
    done = subprocess.run(
        ["unshare", "-rm", "sh", "-c", script],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    err, _, left = done.stderr.partition("--- left:\n")
    lines = [line for line in err.strip().splitlines() if not line.startswith("evaluating ")]
    return done.returncode, lines, sorted(left.split())


@pytest.mark.parametrize(
    "args, named",
    [
        (("eval", "--policy", "idle", "--episodes", "1", "--json", "{disk}/e.json"), "e.json"),
        (("eval", "--policy", "idle", "--episodes", "1", "--record", "{disk}/rec"), "rec/"),
    ],
    ids=["eval-json", "eval-record"],
)
def test_eval_onto_a_full_disk_is_one_line_and_leaves_no_torn_file(
    tmp_path: Path, args: tuple[str, ...], named: str
) -> None:
    code, lines, left = _on_a_full_disk(tmp_path, *args)
    assert code == 2, lines
    assert "Traceback" not in "\n".join(lines)
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"drive-rl: error: {tmp_path / 'disk' / named}"), lines
    assert lines[0].endswith("no space left on device; free space and run the command again")
    assert set(left) <= {"filler", "rec"}, left  # no e.json, no temp file
    assert "e.json" not in left


def test_replay_save_onto_a_full_disk_leaves_no_temp_file(trained_run, tmp_path: Path) -> None:
    _, run_dir = trained_run
    code, lines, left = _on_a_full_disk(
        tmp_path, "replay", str(run_dir), "--episode", "0", "--save", "{disk}/r.rrd"
    )
    assert code == 2, lines
    assert lines == [
        f"drive-rl: error: {tmp_path / 'disk' / 'r.rrd'}: no space left on device; free space "
        "and run the command again"
    ]
    assert left == ["filler"], left
