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
import sys
import tempfile
from pathlib import Path

from drive_rl.commands.evaluate import evaluate_policies, find_candidates
from drive_rl.errors import UserError
from drive_rl.viz.replay import (
    NO_DISPLAY,
    find_recordings,
    has_display,
    newest_complete,
    open_viewer,
    save_recordings,
)


def record_fresh(args: argparse.Namespace, out_dir: Path) -> list[Path]:
    """Run ``--checkpoint`` greedily for ``--episodes`` episodes; the recordings it wrote."""
    candidates = find_candidates([args.checkpoint], [])
    scenario = args.scenario or candidates[0].scenario
    if scenario is None:
        raise UserError("--scenario: needed (the checkpoint does not name one)")
    evaluate_policies(candidates, scenario, args.episodes, args.seed, 1, out_dir, progress=True)
    files = sorted(out_dir.glob("*.rrd"))
    if not files:
        raise UserError(f"{args.checkpoint}: no episode was recorded")
    return files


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
    if viewer_wanted and not args.web and not has_display():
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
        return open_viewer(files, args.web)
