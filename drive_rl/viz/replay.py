"""Recorded episodes: found in a run directory, saved as one file, shown in the Rerun viewer.

``drive-rl replay`` (``commands/replay.py``) composes these with the evaluation loop.
Sources: an ``.rrd`` file, or a run directory (its ``episodes/*.rrd``; ``--episode N`` picks one).
Outputs: the native viewer (needs a display), ``--web`` (Rerun's web viewer on localhost),
``--save out.rrd`` (one file; several episodes stay separate recordings in it, merged with
``rerun rrd merge``). Existing output files are never overwritten.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

from drive_rl.errors import UserError

NO_DISPLAY = (
    "no display for the Rerun viewer (DISPLAY and WAYLAND_DISPLAY are unset): "
    "use --save out.rrd to write a file, --web to serve the web viewer, "
    "or --screenshot out.png"
)
_EPISODE_NUMBER = re.compile(r"-(\d+)(?:-partial)?(?:-\d+)?$")


def episode_number(path: Path) -> int | None:
    """The loop's episode number in a recorder's file name (``train-000010.rrd`` -> 10)."""
    match = _EPISODE_NUMBER.search(path.stem)
    return int(match.group(1)) if match else None


def find_recordings(source: str, episode: int | None) -> list[Path]:
    """The ``.rrd`` files ``source`` names, in order; a UserError if there are none."""
    path = Path(source)
    if not path.exists():
        raise UserError(f"{source}: no such file or directory")
    if path.is_file():
        if path.suffix != ".rrd":
            raise UserError(f"{source}: not an .rrd file")
        if episode is not None:
            raise UserError("--episode picks from a run directory, not from one .rrd file")
        return [path]
    folder = path / "episodes" if (path / "episodes").is_dir() else path
    run_dir = (path / "config.toml").is_file()  # its train.rrd holds curves, not an episode
    files = sorted(f for f in folder.glob("*.rrd") if not (run_dir and f.parent == path))
    if not files:
        hint = f"; record some: drive-rl replay --checkpoint {source} --save OUT.rrd"
        raise UserError(
            f"{source}: no episode recordings (.rrd) in {folder}" + (hint if run_dir else "")
        )
    if episode is None:
        return files
    chosen = [f for f in files if episode_number(f) == episode]
    if not chosen:
        numbers = sorted({n for f in files if (n := episode_number(f)) is not None})
        shown = ", ".join(map(str, numbers[:20])) + (" ..." if len(numbers) > 20 else "")
        raise UserError(f"{source}: no recording of episode {episode} (recorded: {shown})")
    return chosen


def newest_complete(files: list[Path]) -> Path:
    """The most recently written recording, preferring whole episodes to ``-partial`` ones."""
    whole = [f for f in files if "-partial" not in f.stem] or files
    return max(whole, key=lambda f: (f.stat().st_mtime, f.name))


def save_recordings(files: list[Path], out: Path) -> Path:
    """One file: a copy of a single recording, or all of them merged as separate recordings."""
    from drive_rl.viz.screenshot import viewer_binary

    if out.suffix != ".rrd":
        raise UserError(f"--save {out}: the file name must end in .rrd")
    if out.exists():
        raise UserError(f"--save {out}: exists already (choose another name)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")  # a full disk leaves no torn --save
    try:
        if len(files) == 1:
            shutil.copyfile(files[0], tmp)
        else:
            done = subprocess.run(
                [str(viewer_binary()), "rrd", "merge", *map(str, files), "-o", str(tmp)],
                capture_output=True,
                text=True,
                check=False,
            )
            if done.returncode != 0:
                raise UserError(
                    f"--save {out}: rerun rrd merge failed: "
                    + (done.stderr.strip().splitlines() or ["no output"])[-1]
                )
        os.replace(tmp, out)
    except OSError as error:
        error.filename, error.filename2 = str(out), None  # the one line names the user's file
        raise
    finally:
        tmp.unlink(missing_ok=True)
    return out


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def open_viewer(files: list[Path], web: bool) -> int:
    from drive_rl.viz.screenshot import viewer_binary

    command = [str(viewer_binary())]
    if web:
        command += ["--web-viewer", "--bind", "127.0.0.1"]
    elif not has_display():
        raise UserError(NO_DISPLAY)
    print(
        f"opening {len(files)} recording(s) in the Rerun {'web ' if web else ''}viewer"
        + (" (Ctrl-C to stop serving)" if web else ""),
        file=sys.stderr,
    )
    try:
        return subprocess.call([*command, *map(str, files)])
    except KeyboardInterrupt:
        return 0
