"""``drive-rl replay``: show recorded episodes in the Rerun viewer, or record fresh ones.

Sources: an ``.rrd`` file, a run directory (its ``episodes/*.rrd``; ``--episode N`` picks one),
or ``--checkpoint X`` (a checkpoint file or run directory), which runs the policy greedily for
``--episodes`` episodes through the one evaluation loop and records each one as it ends.
Outputs: the native viewer (needs a display), ``--web`` (Rerun's web viewer on localhost),
``--save out.rrd`` (one file; several episodes stay separate recordings in it, merged with
``rerun rrd merge``), ``--screenshot out.png [--at STEP]`` (the headless viewer; of several
episodes, the newest whole one). A run directory opened in a viewer brings its ``train.rrd``
(training curves) along.
Existing output files are never overwritten.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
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
    files = sorted(folder.glob("*.rrd"))
    if not files:
        raise UserError(f"{source}: no episode recordings (.rrd) in {folder}")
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


def record_fresh(args: argparse.Namespace, out_dir: Path) -> list[Path]:
    """Run ``--checkpoint`` greedily for ``--episodes`` episodes; the recordings it wrote."""
    from drive_rl.training.commands import _candidates, evaluate_policies

    candidates = _candidates(argparse.Namespace(target=[args.checkpoint], policy=[]))
    scenario = args.scenario or candidates[0].scenario
    if scenario is None:
        raise UserError("--scenario: needed (the checkpoint does not name one)")
    evaluate_policies(candidates, scenario, args.episodes, args.seed, 1, out_dir, progress=True)
    files = sorted(out_dir.glob("*.rrd"))
    if not files:
        raise UserError(f"{args.checkpoint}: no episode was recorded")
    return files


def save_recordings(files: list[Path], out: Path) -> Path:
    """One file: a copy of a single recording, or all of them merged as separate recordings."""
    from drive_rl.viz.screenshot import viewer_binary

    if out.suffix != ".rrd":
        raise UserError(f"--save {out}: the file name must end in .rrd")
    if out.exists():
        raise UserError(f"--save {out}: exists already (choose another name)")
    out.parent.mkdir(parents=True, exist_ok=True)
    if len(files) == 1:
        tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
        shutil.copyfile(files[0], tmp)
        os.replace(tmp, out)
        return out
    done = subprocess.run(
        [str(viewer_binary()), "rrd", "merge", *map(str, files), "-o", str(out)],
        capture_output=True,
        text=True,
        check=False,
    )
    if done.returncode != 0:
        raise UserError(
            f"--save {out}: rerun rrd merge failed: "
            + (done.stderr.strip().splitlines() or ["no output"])[-1]
        )
    return out


def _has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _open_viewer(files: list[Path], web: bool) -> int:
    from drive_rl.viz.screenshot import viewer_binary

    command = [str(viewer_binary())]
    if web:
        command += ["--web-viewer", "--bind", "127.0.0.1"]
    elif not _has_display():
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


def replay_command(args: argparse.Namespace) -> int:
    if args.checkpoint is None and args.source is None:
        raise UserError("replay: give a run directory or an .rrd file, or --checkpoint X")
    if args.checkpoint is not None and args.source is not None:
        raise UserError("replay: give either a recording source or --checkpoint, not both")
    if args.at is not None and args.screenshot is None:
        raise UserError("--at STEP: only with --screenshot")
    if args.screenshot is not None:
        png = Path(args.screenshot)
        if png.suffix.lower() != ".png":
            raise UserError(f"--screenshot {png}: the file name must end in .png")
        if png.exists():
            raise UserError(f"--screenshot {png}: exists already (choose another name)")
        from drive_rl.viz.screenshot import VULKAN_HINT, has_vulkan_driver

        if not has_vulkan_driver():  # before spending minutes on fresh episodes
            raise UserError(VULKAN_HINT)
    viewer_wanted = args.save is None and args.screenshot is None
    if viewer_wanted and not args.web and not _has_display():
        raise UserError(NO_DISPLAY)
    if args.save is not None and Path(args.save).exists():
        raise UserError(f"--save {args.save}: exists already (choose another name)")
    with tempfile.TemporaryDirectory(prefix="drive-rl-replay-") as scratch:
        if args.checkpoint is not None:
            if args.episodes < 1:
                raise UserError(f"--episodes {args.episodes}: must be at least 1")
            files = record_fresh(args, Path(scratch))
        else:
            files = find_recordings(args.source, args.episode)
        if args.save is not None:
            out = save_recordings(files, Path(args.save))
            print(f"wrote {out} ({len(files)} episode(s))")
        if args.screenshot is not None:
            from drive_rl.viz.screenshot import take_screenshot

            chosen = newest_complete(files)
            shot = take_screenshot(chosen, Path(args.screenshot), at_step=args.at)
            print(f"wrote {shot.path} (from {chosen.name})")
            for warning in shot.warnings:
                print(f"viewer: {warning}", file=sys.stderr)
        if args.save is not None or args.screenshot is not None:
            return 0
        run_curves = Path(args.source or "") / "train.rrd"
        if args.source is not None and args.episode is None and run_curves.is_file():
            files.append(run_curves)  # the run's training curves beside its episodes
        return _open_viewer(files, args.web)
