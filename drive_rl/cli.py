"""The ``drive-rl`` command line. It only composes: every command's work lives in its layer.

Importing this module must stay fast: no torch, highway_env, libsumo or rerun at import time
(``tests/test_cli.py`` checks ``sys.modules``). Each handler imports what it needs when it runs.
A :class:`UserError` becomes one line on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import errno
import sys
from collections.abc import Callable, Sequence
from typing import Any

from drive_rl import arguments as bounds
from drive_rl.agents.registry import AGENT_NAMES, BASELINE_NAMES
from drive_rl.errors import ONE_LINE_PRINTED, UserError
from drive_rl.limits import DEFAULT_TRAIN_STEPS, EXIT_INTERRUPTED, EXIT_USER_ERROR


class _Parser(argparse.ArgumentParser):
    """argparse, but a bad flag is one line and exit 2 (argparse prints usage and a paragraph)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        # main() prints "drive-rl: error: "; a subcommand's parser adds its own name
        command = self.prog.removeprefix("drive-rl").strip()
        raise UserError(f"{command}: {message}" if command else message)


Handler = Callable[[argparse.Namespace], int | None]


# --- scenario ----------------------------------------------------------------------------------
def _scenario_list(args: argparse.Namespace) -> int:
    from drive_rl.commands.scenario import list_command

    return list_command(args)


def _scenario_check(args: argparse.Namespace) -> int:
    from drive_rl.commands.scenario import check_command

    return check_command(args)


def _scenario_new(args: argparse.Namespace) -> int:
    from drive_rl.commands.scenario import new_command

    return new_command(args)


def _add_scenario(sub: argparse._SubParsersAction) -> None:
    scenario = sub.add_parser("scenario", help="list, check and create scenarios")
    actions = scenario.add_subparsers(dest="scenario_command", required=True, parser_class=_Parser)
    listing = actions.add_parser("list", help="the shipped scenarios")
    listing.set_defaults(handler=_scenario_list)
    check = actions.add_parser("check", help="validate a scenario with SUMO's own tools")
    check.add_argument("path", help="scenario name, folder or scenario.toml")
    check.set_defaults(handler=_scenario_check)
    new = actions.add_parser("new", help="write a straight SUMO highway scenario")
    new.add_argument("name", help="the scenario's name and folder name")
    new.add_argument(
        "--dir", type=bounds.output_dir, default=None, help="parent folder (default: ./scenarios)"
    )
    new.add_argument("--lanes", type=int, default=3, help="lanes (1 to 8; default 3)")
    new.add_argument(
        "--length-m",
        type=float,
        default=2000.0,
        help="road length [m] (200 to 50000; default 2000)",
    )
    new.add_argument(
        "--speed-limit-mps",
        type=float,
        default=33.3,
        help="speed limit [m/s] (default 33.3); target speeds 0.6/0.75/0.9 of it",
    )
    new.add_argument(
        "--traffic-vph-per-lane",
        type=float,
        default=1200.0,
        help="traffic flow [vehicles/h/lane] (0 to 2500; default 1200)",
    )
    new.add_argument(
        "--force", action="store_true", help="overwrite the scenario's files in an existing folder"
    )
    new.set_defaults(handler=_scenario_new)


# --- train / eval ------------------------------------------------------------------------------
def _train(args: argparse.Namespace) -> int | None:
    from drive_rl.commands.train import train_command

    return train_command(args)


def _eval(args: argparse.Namespace) -> int | None:
    from drive_rl.commands.evaluate import eval_command

    return eval_command(args)


def _quickstart(args: argparse.Namespace) -> int | None:
    from drive_rl.commands.train import quickstart_command

    return quickstart_command(args)


def _add_train(sub: argparse._SubParsersAction) -> None:
    train = sub.add_parser("train", help="train a policy")
    # defaults None: with --resume the run's own values apply, and a conflicting flag is an error
    train.add_argument(
        "--scenario",
        type=bounds.scenario,
        default=None,
        help="scenario name or path (default: highway)",
    )
    train.add_argument("--agent", default=None, choices=AGENT_NAMES, help="default: dqn")
    train.add_argument(
        "--steps",
        type=bounds.count,
        default=None,
        help=f"decisions to train for, summed over envs (default: {DEFAULT_TRAIN_STEPS})",
    )
    train.add_argument("--seed", type=bounds.seed, default=None, help="default: 0")
    train.add_argument(
        "--envs",
        type=bounds.envs,
        default=None,
        help="environments in parallel, one worker process each (default: 1; at most "
        f"{bounds.ENVS_PER_CORE} per core without --force-envs)",
    )
    train.add_argument("--force-envs", action="store_true", help="allow --envs above that")
    train.add_argument(
        "--out", type=bounds.output_dir, default=None, help="run directory (default: runs/<name>)"
    )
    train.add_argument(
        "--resume",
        type=bounds.existing_dir_or_file,
        default=None,
        metavar="RUN_DIR",
        help="continue a run exactly (optionally with a larger --steps)",
    )
    train.add_argument("--preset", default=None, help="hyperparameter TOML file")
    train.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one hyperparameter, TOML syntax (repeatable)",
    )
    train.add_argument(
        "--checkpoint-every",
        type=bounds.count,
        default=None,
        metavar="STEPS",
        help="default: a tenth of --steps, at most 5000 (and every 5 minutes)",
    )
    train.add_argument(
        "--eval-every",
        type=bounds.count_or_zero,
        default=None,
        metavar="STEPS",
        help="default: 5000 (0: only at the end)",
    )
    train.add_argument(
        "--eval-episodes", type=bounds.count_or_zero, default=None, help="default: 10"
    )
    train.add_argument(
        "--record-every",
        type=bounds.count_or_zero,
        default=None,
        metavar="EPISODES",
        help="record every Kth training episode as .rrd (default: 50; 0: none)",
    )
    _add_ray(train, "each env in a Ray actor")
    train.add_argument("--no-progress", action="store_true")
    train.set_defaults(handler=_train)

    evaluate = sub.add_parser("eval", help="evaluate policies or baselines")
    evaluate.add_argument("target", nargs="*", help="checkpoint files or run directories")
    evaluate.add_argument(
        "--policy",
        action="append",
        default=[],
        choices=BASELINE_NAMES,
        help="a baseline policy (repeatable)",
    )
    evaluate.add_argument(
        "--scenario",
        type=bounds.scenario,
        default=None,
        help="default: the checkpoint's scenario, else highway",
    )
    evaluate.add_argument("--episodes", type=bounds.count, default=20)
    evaluate.add_argument(
        "--seed",
        type=bounds.seed,
        default=10_000,
        help="first evaluation seed (disjoint from training seeds)",
    )
    evaluate.add_argument(
        "--shield",
        choices=("on", "off"),
        default=None,
        help="evaluate with or without the scenario's safety shield (default: as it says)",
    )
    evaluate.add_argument("--envs", type=bounds.envs, default=1)
    evaluate.add_argument("--force-envs", action="store_true", help="allow many --envs per core")
    evaluate.add_argument(
        "--json", type=bounds.output_file, default=None, help="write the results here"
    )
    evaluate.add_argument(
        "--record",
        type=bounds.output_dir,
        default=None,
        metavar="DIR",
        help="record each episode as .rrd in DIR",
    )
    evaluate.set_defaults(handler=_eval)

    quick = sub.add_parser("quickstart", help="the main job: train, evaluate, record")
    quick.add_argument("--scenario", type=bounds.scenario, default="highway")
    quick.add_argument("--steps", type=bounds.count, default=None, help="default: 4000")
    quick.add_argument("--seed", type=bounds.seed, default=0)
    quick.add_argument("--out", type=bounds.output_dir, default=None)
    quick.add_argument("--no-progress", action="store_true")
    quick.set_defaults(handler=_quickstart)


def _add_ray(parser: argparse.ArgumentParser, what: str) -> None:
    """``--ray [ADDRESS]``, the same for every command that can use Ray."""
    parser.add_argument(
        "--ray",
        nargs="?",
        const="local",
        default=None,
        metavar="ADDRESS",
        help=f"{what}: no ADDRESS starts a private Ray on 127.0.0.1; 'auto', HOST:PORT or "
        "ray://HOST:PORT joins a cluster (pip install 'drive-rl[ray]'; docs/cluster.md)",
    )


# --- sweep -------------------------------------------------------------------------------------
def _sweep(args: argparse.Namespace) -> int | None:
    from drive_rl.commands.sweep import sweep_command

    return sweep_command(args)


def _add_sweep(sub: argparse._SubParsersAction) -> None:
    sweep = sub.add_parser("sweep", help="train a grid of settings x seeds, then one table")
    sweep.add_argument(
        "--scenario", type=bounds.scenario, default="highway", help="scenario name or path"
    )
    sweep.add_argument("--agent", default="dqn", choices=AGENT_NAMES)
    sweep.add_argument("--seeds", default="0-4", help="0-4 or 0,2,7 (default 0-4)")
    sweep.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=V1,V2",
        help="a hyperparameter and its values, TOML syntax (repeatable: the grid is the product)",
    )
    sweep.add_argument("--steps", type=bounds.count, default=DEFAULT_TRAIN_STEPS)
    sweep.add_argument("--envs", type=bounds.envs, default=1, help="envs per trial")
    sweep.add_argument("--eval-episodes", type=bounds.count, default=10)
    sweep.add_argument("--jobs", type=bounds.count, default=1, help="trials at once (local)")
    sweep.add_argument("--out", type=bounds.output_dir, default=None, help="the sweep's folder")
    _add_ray(sweep, "trials as Ray tasks, 1 CPU each")
    sweep.set_defaults(handler=_sweep)


# --- replay ------------------------------------------------------------------------------------
def _replay(args: argparse.Namespace) -> int | None:
    from drive_rl.commands.replay import replay_command

    return replay_command(args)


def _add_replay(sub: argparse._SubParsersAction) -> None:
    replay = sub.add_parser("replay", help="replay episodes in the Rerun viewer")
    replay.add_argument("source", nargs="?", help="a run directory or an .rrd file")
    replay.add_argument(
        "--episode",
        type=bounds.count_or_zero,
        default=None,
        help="the recorded episode number to show (default: all)",
    )
    replay.add_argument(
        "--checkpoint",
        default=None,
        help="run this checkpoint (file or run directory) fresh and record it",
    )
    replay.add_argument(
        "--scenario",
        type=bounds.scenario,
        default=None,
        help="with --checkpoint: scenario (default: the checkpoint's)",
    )
    replay.add_argument("--episodes", type=bounds.count, default=1, help="with --checkpoint")
    replay.add_argument(
        "--seed", type=bounds.seed, default=20_000, help="with --checkpoint: first episode seed"
    )
    replay.add_argument(
        "--save",
        type=bounds.output_file,
        default=None,
        metavar="OUT.rrd",
        help="write the recording(s) to a file instead of opening a viewer",
    )
    replay.add_argument("--web", action="store_true", help="serve Rerun's web viewer on localhost")
    replay.add_argument(
        "--screenshot",
        type=bounds.output_file,
        default=None,
        metavar="OUT.png",
        help="render the (last) episode in the headless viewer to a PNG",
    )
    replay.add_argument(
        "--at",
        type=bounds.count_or_zero,
        default=None,
        metavar="STEP",
        help="with --screenshot: the decision step to show (default: the last)",
    )
    replay.set_defaults(handler=_replay)


# --- benchmark ---------------------------------------------------------------------------------
def _benchmark(args: argparse.Namespace) -> int | None:
    from drive_rl.commands.benchmark import benchmark_command

    return benchmark_command(args)


def _add_benchmark(sub: argparse._SubParsersAction) -> None:
    bench = sub.add_parser("benchmark", help="train and evaluate a pinned suite; tables, plots")
    bench.add_argument(
        "name", nargs="?", help="suite in drive_rl/benchmarks.toml (default: highway)"
    )
    bench.add_argument("--quick", action="store_true", help="the small suite 'quick'")
    bench.add_argument("--seeds", type=bounds.count, default=None, help="training seeds to run")
    bench.add_argument("--seed", type=bounds.seed, default=None, help="first training seed")
    bench.add_argument("--eval-seed", type=bounds.seed, default=None, help="first eval seed")
    bench.add_argument(
        "--out", type=bounds.output_dir, default=None, help="default: benchmarks/NAME"
    )
    bench.add_argument("--envs", type=bounds.envs, default=2, help="evaluation envs (default 2)")
    bench.add_argument("--force-envs", action="store_true", help="allow many --envs per core")
    _add_ray(bench, "the training runs' envs in Ray actors")
    bench.set_defaults(handler=_benchmark)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="drive-rl",
        description="Train, evaluate and replay lane-change policies on highway-env and SUMO.",
    )
    from drive_rl import __version__

    parser.add_argument("--version", action="version", version=f"drive-rl {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _add_scenario(sub)
    _add_train(sub)
    _add_replay(sub)
    _add_benchmark(sub)
    _add_sweep(sub)
    return parser


def _check_together(args: argparse.Namespace) -> None:
    """Bounds that depend on two flags; then defaults that depend on others."""
    if hasattr(args, "force_envs"):
        try:
            bounds.check_envs(args.envs, args.force_envs)
        except argparse.ArgumentTypeError as error:
            raise UserError(f"{args.command}: argument --envs: {error}") from None
    if args.command == "train" and args.resume is None and args.checkpoint_every is None:
        from drive_rl.training.checkpoint import default_checkpoint_every

        steps = args.steps if args.steps is not None else DEFAULT_TRAIN_STEPS
        args.checkpoint_every = default_checkpoint_every(steps)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the command is, as Ctrl-C is: its ``finally`` blocks and context
    managers run (worker pools closed, a ``sumo`` child killed by ``subprocess.run``), then one
    line. ``train`` replaces it with its own handler while it trains (a checkpoint first)."""


def _terminated(signum: int, frame: Any) -> None:
    # An exception raised inside a finaliser (``__del__``, run by the garbage collector wherever
    # the main thread happens to be; rerun's RecordingStream has one) is printed as "Exception
    # ignored" and swallowed: the command then ran to its end and exited 0. There the signal is
    # sent again a moment later instead, when the finaliser has returned.
    while frame is not None:
        if frame.f_code.co_name == "__del__":
            import os
            import threading

            threading.Timer(0.05, os.kill, (os.getpid(), signum)).start()
            return
        frame = frame.f_back
    _STOP["raised"] = True
    raise Terminated


# Set once a stop has been raised: from then on an error inside a finaliser is a consequence of
# the stop (an object the signal cut short in its ``__init__``, such as a rerun RecordingStream
# without its ``inner``, fails in its ``__del__`` when the traceback lets it go) and is not
# printed after the command's one line. Seen once in CI, in a SIGTERM'd eval that was recording.
_STOP = {"raised": False}


def _stop_again_when_swallowed(unraisable: Any) -> None:
    """``sys.unraisablehook``: Ctrl-C or SIGTERM raised where Python cannot raise (a weakref
    callback, such as the import system's module locks, or a finaliser the frame check above
    missed) is swallowed there, and the command ran to its end (seen once in 150 signals at
    random moments). The same signal is sent again a moment later instead. Anything else goes
    to Python's own hook."""
    if unraisable.exc_type is not None and issubclass(unraisable.exc_type, KeyboardInterrupt):
        import os
        import signal
        import threading

        signum = signal.SIGTERM if issubclass(unraisable.exc_type, Terminated) else signal.SIGINT
        threading.Timer(0.05, os.kill, (os.getpid(), signum)).start()
        return
    if _STOP["raised"]:
        return
    sys.__unraisablehook__(unraisable)


def _keep_torch_out_of_the_temp_folder() -> None:
    """torch makes ``$TMPDIR/torchinductor_$USER`` when an optimizer is built (fused Adam), and
    leaves it: every run would leave one in the temp folder. Its place is drive-rl's cache
    instead (workers inherit it); a value the user set stays."""
    import os

    from drive_rl.traffic.sumo_files import cache_dir

    os.environ.setdefault("TORCHINDUCTOR_CACHE_DIR", str(cache_dir() / "torchinductor"))


EXIT_STDOUT_GONE = 128 + 13
"""The reader of the output went away (``drive-rl scenario list | head -3``): the code of a
process that SIGPIPE ended, as ``yes | head`` gives, without Python's traceback."""


def _stdout_gone() -> bool:
    """Whether stdout is a pipe whose reader closed it (poll reports an error on its write end);
    if so, stdout is pointed at /dev/null, so that nothing more (the exit's flush) tries it."""
    import contextlib
    import os
    import select

    try:
        fd = sys.stdout.fileno()
        poller = select.poll()
        poller.register(fd, select.POLLOUT)
        events = poller.poll(0)
    except (OSError, ValueError, AttributeError):  # no stdout, or not one with a descriptor
        return False
    if not any(event & select.POLLERR for _, event in events):
        return False
    with contextlib.suppress(OSError, ValueError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, fd)
        os.close(devnull)
    return True


def main(argv: Sequence[str] | None = None) -> int:
    import signal

    _STOP["raised"] = False
    try:
        previous = signal.signal(signal.SIGTERM, _terminated)
    except ValueError:  # not the main thread: no handlers there
        previous = None
    else:
        previous_hook, sys.unraisablehook = sys.unraisablehook, _stop_again_when_swallowed
    try:
        args = build_parser().parse_args(argv)
        _check_together(args)
        _keep_torch_out_of_the_temp_folder()
        code = args.handler(args)
    except UserError as error:
        print(f"drive-rl: error: {error}", file=sys.stderr)
        ONE_LINE_PRINTED.set()
        return EXIT_USER_ERROR
    except Terminated:
        _STOP["raised"] = True
        print("drive-rl: stopped (SIGTERM)", file=sys.stderr)
        return EXIT_INTERRUPTED
    except KeyboardInterrupt:
        _STOP["raised"] = True
        print("drive-rl: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        if not _stdout_gone():
            raise  # a pipe to a worker, not the reader of the output
        return EXIT_STDOUT_GONE
    except OSError as error:
        if error.errno not in (errno.ENOSPC, errno.EDQUOT):
            raise
        where = error.filename or "a file it writes"  # (writes are atomic: no torn file left)
        print(
            f"drive-rl: error: {where}: no space left on device; free space and run the "
            "command again",
            file=sys.stderr,
        )
        ONE_LINE_PRINTED.set()
        return EXIT_USER_ERROR
    finally:
        if previous is not None:
            if _STOP["raised"]:
                import gc

                gc.collect()  # what the stop cut short is let go while the hook above holds
            signal.signal(signal.SIGTERM, previous)
            sys.unraisablehook = previous_hook
    return int(code or 0)


def run() -> None:
    """The process's entry point (the ``drive-rl`` script, ``python -m drive_rl``): :func:`main`,
    then an exit without the interpreter's teardown of its modules, which takes 1-3 s after a
    command has done everything (torch's and highway-env's modules; measured 1.2-2.7 s on an
    idle 2-core machine, more under load, and a SIGTERM'd run looked as if it did not stop).
    What a normal exit does that matters is done first: other non-daemon threads are joined,
    the atexit handlers run (multiprocessing's children, Ray's shutdown, rerun's flush) and
    stdout and stderr are flushed. Every file a command writes is closed by the command itself
    (atomic writes, sinks closed in ``finally``), so no buffer is left to the teardown.
    ``SystemExit`` from the parser (``--help``, a usage error) leaves the normal way."""
    import atexit
    import contextlib
    import os
    import threading

    code = main()
    for thread in threading.enumerate():
        if thread is not threading.main_thread() and not thread.daemon:
            thread.join()
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):  # a closed pipe: nothing can reach it
            stream.flush()
    os._exit(code)


if __name__ == "__main__":
    run()
