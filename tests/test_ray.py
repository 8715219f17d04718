"""Env workers on a real Ray cluster of two nodes on this machine (127.0.0.1 only).

The session fixture starts a head (``ray start --head``) and joins a second node
(``ray start --address``), one CPU each, and stops both at the end. One training run with
``--ray``'s pool puts its two env actors on both nodes, loses one (SIGKILL) mid-training, and
must still equal the same run on local workers: same seed, same metrics. A stopped (SIGSTOP)
actor is replaced after the wait limit and a back-off, and SIGTERM ends a wait on one.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

# Ray 2.60 turns token authentication on for a head it starts; a joining node and a driver use
# the token only where the mode is said, and the driver reads the mode at import
os.environ.setdefault("RAY_AUTH_MODE", "token")
pytest.importorskip("ray")

from test_faults import straight_dqn  # noqa: F401  (the run on local workers, a fixture)

from drive_rl.agents.dqn import DQNConfig
from drive_rl.training.hooks import RunOutputs
from drive_rl.training.train import TrainSettings, train

RAY = str(Path(sys.executable).with_name("ray"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _ray_node(command: list[str], env: dict[str, str], log: Path) -> subprocess.Popen:
    """``ray start ... --block`` in its own process group (its GCS, raylet and workers join it),
    once it says it runs; the group is what ``_stop`` signals, never the machine's Ray."""
    with log.open("w") as out:
        node = subprocess.Popen(
            [*command, "--block"], stdout=out, stderr=subprocess.STDOUT, env=env,
            start_new_session=True,
        )  # fmt: skip
    deadline = time.monotonic() + 120
    while "Ray runtime started" not in log.read_text():
        if node.poll() is not None or time.monotonic() > deadline:
            _stop(node)
            pytest.fail(f"{' '.join(command[1:3])} failed:\n{log.read_text()[-3000:]}")
        time.sleep(0.2)
    return node


def _stop(node: subprocess.Popen) -> None:
    """SIGTERM to the node's process group, SIGKILL to what is left after 5 s (a node's GCS and
    ``ray start`` itself take 20 s and more to go on SIGTERM under load; a test's node keeps
    nothing worth a graceful stop)."""
    for sig, wait_s in ((signal.SIGTERM, 5), (signal.SIGKILL, 10)):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(node.pid, sig)
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and _group_alive(node.pid):
            node.poll()
            time.sleep(0.2)
    with contextlib.suppress(subprocess.TimeoutExpired):  # (a teardown that raised here left
        node.wait(timeout=10)  # the second node running and the cluster's folder in /tmp)


def _remove(folder: Path, nodes: list[subprocess.Popen]) -> None:
    """The cluster's folder, removed again until it stays gone and no process of the nodes'
    groups is left to write in it (at most 30 s; before: one ``rmtree`` while a GCS still
    wrote its logs under load, and a ``drive-rl-ray-*`` folder stayed in /tmp)."""
    deadline = time.monotonic() + 30
    while True:
        shutil.rmtree(folder, ignore_errors=True)
        alive = any(_group_alive(node.pid) for node in nodes)
        if (not alive and not folder.exists()) or time.monotonic() > deadline:
            return
        time.sleep(0.5)


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def _token_env(folder: Path) -> dict[str, str]:
    """The environment of a fresh machine's cluster (docs/cluster.md): token auth, the token
    made by ``ray get-auth-token --generate`` under ``folder`` as HOME, read through
    ``RAY_AUTH_TOKEN_PATH``."""
    env = {**os.environ, "HOME": str(folder), "RAY_AUTH_MODE": "token"}
    env["RAY_USAGE_STATS_ENABLED"] = "0"
    env.pop("RAY_AUTH_TOKEN_PATH", None)
    env.pop("RAY_AUTH_TOKEN", None)
    subprocess.run(
        [RAY, "get-auth-token", "--generate"], check=True, capture_output=True, timeout=60, env=env
    )
    token = folder / ".ray" / "auth_token"
    assert token.is_file()
    env["RAY_AUTH_TOKEN_PATH"] = str(token)
    return env


def _head_command(port: int, common: list[str]) -> list[str]:
    head = [RAY, "start", "--head", "--node-ip-address", "127.0.0.1", "--port", str(port)]
    return [*head, "--include-dashboard", "false", *common]


@pytest.fixture(scope="module")
def ray_cluster() -> Iterator[str]:
    """A head and a second node on 127.0.0.1, one CPU each; the driver connected. This module's
    (its tests that start no cluster of their own come before the ones that use it): stopped at
    the module's end, not left idling beside every later file of the worker (as a session's was).

    As on a fresh machine (docs/cluster.md): ``ray get-auth-token --generate`` makes the token,
    here under a temporary HOME, never the user's; the nodes and this driver read it through
    ``RAY_AUTH_TOKEN_PATH``; the cluster's files go to the same temporary folder.
    """
    import ray

    if not Path(RAY).exists() or shutil.which("ray", path=str(Path(RAY).parent)) is None:
        pytest.skip("the ray command is not installed")
    folder = Path(tempfile.mkdtemp(prefix="drive-rl-ray-"))  # short: Ray's sockets live here
    port = _free_port()
    address = f"127.0.0.1:{port}"
    keys = ("RAY_AUTH_MODE", "RAY_AUTH_TOKEN_PATH", "RAY_AUTH_TOKEN", "RAY_USAGE_STATS_ENABLED")
    saved = {key: os.environ.get(key) for key in keys}
    os.environ.pop("RAY_AUTH_TOKEN", None)
    os.environ.update({"RAY_AUTH_MODE": "token", "RAY_USAGE_STATS_ENABLED": "0"})
    env = _token_env(folder)
    os.environ["RAY_AUTH_TOKEN_PATH"] = env["RAY_AUTH_TOKEN_PATH"]
    common = ["--num-cpus", "1", "--disable-usage-stats", "--temp-dir", str(folder)]
    head = _head_command(port, common)
    second = [RAY, "start", "--address", address, "--node-ip-address", "127.0.0.1", *common]
    nodes: list[subprocess.Popen] = []
    try:
        nodes.append(_ray_node(head, env, folder / "head.log"))
        nodes.append(_ray_node(second, env, folder / "node.log"))
        ray.init(address=address, log_to_driver=False)
        yield address
    finally:
        with contextlib.suppress(Exception):  # the nodes and the folder go whatever it says
            ray.shutdown()
        for node in reversed(nodes):
            _stop(node)
        _remove(folder, nodes)
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


_HELD_UP = """
import socket, sys, time
from drive_rl.training import ray_cluster
ray_cluster.HEAD_WATCH_S, ray_cluster.HEAD_STOP_WITHIN_S = 0.2, 1.0
head = socket.create_server(("127.0.0.1", 0))
address = f"127.0.0.1:{head.getsockname()[1]}"
ray_cluster.start_head_watch(address, connected=lambda: True)
time.sleep(0.6)  # the head answers: nothing happens
print("answered", flush=True)
head.close()  # the head lost
if sys.argv[1] == "printed":  # the main thread stops the run in its line, as train does
    time.sleep(1.0)
    try:
        ray_cluster.raise_if_head_lost()
    except Exception as error:
        print(f"drive-rl: error: {error}", file=sys.stderr, flush=True)
        from drive_rl.errors import ONE_LINE_PRINTED
        ONE_LINE_PRINTED.set()
    time.sleep(2.0)  # past the watch's 1 s: it must not end the process
    sys.exit(5)
time.sleep(60)  # held up where no check of the pool runs (a call into Ray, say)
"""


@pytest.mark.parametrize("main_thread", ["held_up", "printed"])
def test_the_head_watch_ends_a_held_up_run_in_one_line(main_thread: str) -> None:
    """The head's watch thread (``ray_cluster._watch_head``) against a real TCP listener that
    stops listening, as a killed head's GCS port does: a main thread held up anywhere is ended
    within ``HEAD_STOP_WITHIN_S`` with the one line and exit code 2 (Ray's core worker would end
    it 60 s after the loss with exit code 1: once seen in CI); a main thread that stops the run
    in its line itself is left to exit as it does, and the line is not printed twice."""
    done = subprocess.run(
        [sys.executable, "-c", _HELD_UP, main_thread], capture_output=True, text=True, timeout=50
    )
    lines = done.stderr.strip().splitlines()
    assert done.stdout.split() == ["answered"], done.stdout
    assert len(lines) == 1 and lines[0].startswith(
        "drive-rl: error: --ray: the Ray head 127.0.0.1:"
    )
    assert "does not answer" in lines[0], done.stderr
    assert done.returncode == (2 if main_thread == "held_up" else 5)


_PRIVATE = """
import json, os, pathlib
from drive_rl.training import ray_cluster
ray_cluster.connect(None)
import ray

@ray.remote(num_cpus=0)
def where():
    return ray.util.get_node_ip_address()

node = ray.nodes()[0]
ports = {
    int(ray.get_runtime_context().gcs_address.rpartition(":")[2]),
    node["NodeManagerPort"], node["ObjectManagerPort"],
}
listening = {}
for table in ("/proc/net/tcp", "/proc/net/tcp6"):
    for row in pathlib.Path(table).read_text().splitlines()[1:]:
        local, state = row.split()[1], row.split()[3]
        host, port = local.split(":")
        if state == "0A" and int(port, 16) in ports:
            listening.setdefault(int(port, 16), []).append(host)
print(json.dumps({
    "gcs": ray.get_runtime_context().gcs_address, "task": ray.get(where.remote()),
    "listening": listening, "folder": str(pathlib.Path(os.environ["RAY_AUTH_TOKEN_PATH"]).parent),
}))
"""
_LOOPBACK = {"0100007F", "0000000000000000FFFF00000100007F", "00000000000000000000000001000000"}


def test_a_private_cluster_is_on_loopback_only_and_leaves_nothing(tmp_path: Path) -> None:
    """``--ray`` with no address (``ray_cluster.connect(None)``) on a fresh machine: Ray's own
    servers (GCS, raylet, object manager) listen on 127.0.0.1 only and a task runs on a node
    named 127.0.0.1 (before, the machine's own address, listening on every interface); no token
    is written into the home, and the cluster's folder is gone after the process exits."""
    home = tmp_path / "home"
    home.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")} | {"HOME": str(home)}
    done = subprocess.run(
        [sys.executable, "-c", _PRIVATE], capture_output=True, text=True, timeout=120, env=env
    )
    assert done.returncode == 0, done.stderr[-2000:]
    seen = json.loads(done.stdout.strip().splitlines()[-1])
    assert seen["gcs"].startswith("127.0.0.1:") and seen["task"] == "127.0.0.1", seen
    assert len(seen["listening"]) == 3, seen
    assert all(set(hosts) <= _LOOPBACK for hosts in seen["listening"].values()), seen
    assert not (home / ".ray").exists() and not Path(seen["folder"]).exists()


@pytest.mark.slow  # 50-70 s: a head of its own started, killed under a run, the run resumed
def test_a_head_lost_mid_run_stops_it_in_one_line_and_it_resumes(tmp_path: Path) -> None:
    """``drive-rl train --ray HOST:PORT``, then the head's whole node killed (GCS, raylet, the
    actors). Before, Ray's core worker ended the trainer 60 s later with a C++ log line and
    exit code 1; now the pool sees the head gone (an actor lost, or a wait past 5 s), the run
    stops in one line, and its last checkpoint resumes on local workers."""
    from conftest import run_cli, write_short_scenario

    scenario = write_short_scenario(tmp_path)
    folder = Path(tempfile.mkdtemp(prefix="drive-rl-ray-"))
    env = _token_env(folder)
    port = _free_port()
    common = ["--num-cpus", "2", "--disable-usage-stats", "--temp-dir", str(folder)]
    head = _ray_node(_head_command(port, common), env, folder / "head.log")
    run = tmp_path / "run"
    train = None
    try:
        args = ["train", "--scenario", str(scenario), "--agent", "dqn", "--envs", "2"]
        args += ["--steps", "400", "--checkpoint-every", "50", "--eval-every", "0"]
        args += ["--record-every", "0", "--ray", f"127.0.0.1:{port}", "--out", str(run)]
        train = subprocess.Popen(
            [sys.executable, "-m", "drive_rl", *args], env=env, stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        deadline = time.monotonic() + 120
        while not (run / "checkpoints" / "step-100.pt").exists():
            assert train.poll() is None and time.monotonic() < deadline, "no checkpoint"
            time.sleep(0.2)
        os.killpg(head.pid, signal.SIGKILL)
        _, err = train.communicate(timeout=90)
        lines = err.strip().splitlines()
        assert train.returncode == 2 and "Traceback" not in err, err[-2000:]
        assert lines[-1].startswith(f"drive-rl: error: --ray: the Ray head 127.0.0.1:{port} "), err
    finally:
        if train is not None and train.poll() is None:
            train.kill()
        _stop(head)
        _remove(folder, [head])
    done = run_cli("train", "--resume", str(run), cwd=tmp_path)  # on local workers
    assert done.returncode == 0, done.stderr[-2000:]
    records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert max(r["step"] for r in records if r["kind"] == "episode") >= 395


class KillActor:
    """A training hook that SIGKILLs env actor 1 of the first Ray pool at its ``at``-th step."""

    def __init__(self, pools: list[Any], at: int | None) -> None:
        self.pools, self.at, self.steps = pools, at, 0

    def keeps(self, episode: int) -> bool:
        return False

    def episode_start(self, *args: Any) -> None:
        pass

    def step(self, *args: Any) -> None:
        self.steps += 1
        if self.steps == self.at:
            os.kill(self.pools[0].pids[1], signal.SIGKILL)

    def episode_end(self, *args: Any) -> None:
        pass

    def close(self) -> None:
        pass


def _run(scenario: Path, out: Path, remote: Any, hook: Any) -> list[dict[str, Any]]:
    settings = TrainSettings(
        scenario=str(scenario),
        agent="dqn",
        steps=40,
        seed=3,
        envs=2,
        checkpoint_every=10**6,
        eval_every=0,
        eval_episodes=0,
        record_every=1,
        log_every=10,
    )
    config = DQNConfig(
        hidden=(16,), buffer_size=200, batch_size=8, learning_starts=10, epsilon_decay_steps=40
    )
    out.mkdir()
    outputs = RunOutputs(episode_recorder=lambda *args: hook)
    train(settings, config, out, progress=False, outputs=outputs, remote=remote)
    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]


def test_actors_on_both_nodes_one_killed_and_the_same_run_as_local(
    ray_cluster: str,
    short_scenario: Path,
    tmp_path: Path,
    straight_dqn: tuple[Path, list[dict[str, Any]]],  # noqa: F811  (the fixture imported)
) -> None:
    from conftest import assert_same_run

    from drive_rl.training.ray_pool import RayPoolMaker

    class Watched(RayPoolMaker):  # keeps the pools it makes, for the hook and the placement check
        pools: list[Any] = []  # noqa: RUF012

        def training_pool(self, scenario: Any, n_envs: int, agent: object) -> Any:
            pool = super().training_pool(scenario, n_envs, agent)
            self.pools.append(pool)
            return pool

    remote = Watched(ray_cluster)
    killed = _run(short_scenario, tmp_path / "ray", remote, KillActor(remote.pools, 13))
    assert len(set(remote.pools[0].nodes)) == 2  # one actor on each node
    restarts = [r for r in killed if r["kind"] == "worker_restart"]
    assert len(restarts) == 1 and restarts[0]["envs"] == [1], killed
    assert restarts[0]["retry_delay_s"] == 1.0  # the back-off after a first failure
    local_dir, local = straight_dqn  # the same run on local workers
    assert [r for r in killed if r["kind"] != "worker_restart"] == local
    assert_same_run(local_dir, tmp_path / "ray")


def test_actors_that_cannot_be_placed_are_one_line_and_a_signal_ends_the_wait(
    ray_cluster: str, short_scenario: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Three 1-CPU actors on a 2-CPU cluster: one line within the (here 3 s) placement limit;
    and SIGTERM during the wait (limit back at 120 s) ends it within seconds, after the
    handler that was there ran (train's marks the run as stopping). Before, the wait ignored
    SIGTERM until its 120 s were up."""
    import threading

    import drive_rl.training.ray_pool as ray_pool
    from drive_rl.errors import UserError
    from drive_rl.traffic.scenario import load_scenario

    scenario = load_scenario(short_scenario)
    monkeypatch.setattr(ray_pool, "START_LIMIT_S", 3.0)
    t0 = time.monotonic()
    placed = r"3 env actors .* not placed within 3 s: the cluster has 2"
    with pytest.raises(UserError, match=placed):
        ray_pool.RayPool(scenario, 3)
    assert time.monotonic() - t0 < 30
    monkeypatch.setattr(ray_pool, "START_LIMIT_S", 120.0)
    seen: list[int] = []
    previous = signal.signal(signal.SIGTERM, lambda number, frame: seen.append(number))
    timer = threading.Timer(2.0, os.kill, (os.getpid(), signal.SIGTERM))
    try:
        t0 = time.monotonic()
        timer.start()
        with pytest.raises(UserError, match="stopped while 3 env actors were being placed"):
            ray_pool.RayPool(scenario, 3)
        assert time.monotonic() - t0 < 20 and seen == [signal.SIGTERM]
    finally:
        timer.cancel()
        signal.signal(signal.SIGTERM, previous)


def test_an_actor_plays_the_mix_this_process_resolved_with_its_override(
    ray_cluster: str, tmp_path: Path
) -> None:
    """A mix resolved here, with the shield switched on in memory (as eval's ``--shield``), its
    files gone since: the actor's episodes play the member each seed draws, with the shield, and
    the same observations and rewards as the same mix in this process (a run under ``--ray``
    trains on what a local run trains on). Before, an actor loaded the scenario's path: no
    shield, and a file not found."""
    import numpy as np
    from test_generated import _write_mix

    from drive_rl.config import with_safety
    from drive_rl.env.driving_env import DrivingEnv
    from drive_rl.traffic.maps import member_for
    from drive_rl.traffic.scenario import load_scenario
    from drive_rl.training.ray_pool import RayPool

    mix = with_safety(load_scenario(_write_mix(tmp_path)), shield=True)
    for file in tmp_path.glob("*.toml"):
        file.unlink()
    drawn = {member_for(mix, seed).name: seed for seed in range(40, 0, -1)}
    seeds, actions = [drawn["zero"], drawn["paid"]], [3, 0, 1]  # an episode of each member
    remote: list[list[tuple[Any, Any, float]]] = []  # per episode: (map, observation, reward)
    pool = RayPool(mix, 1)
    try:
        for seed in seeds:
            obs, infos = pool.reset({0: seed})
            assert infos[0] is not None and "unsafe_mask" in infos[0]  # the shield judges
            remote.append([(infos[0]["map"], obs[0], 0.0)])
            for action in actions:
                obs, rewards, *_ = pool.step(np.array([action]))
                remote[-1].append((None, obs[0], float(rewards[0])))
    finally:
        pool.close()
    here: list[list[tuple[Any, Any, float]]] = []
    env = DrivingEnv(mix)
    try:
        for seed in seeds:
            first, info = env.reset(seed=seed)
            here.append([(info["map"], first, 0.0)])
            for action in actions:
                step = env.step(action)
                here[-1].append((None, step[0], float(np.float32(step[1]))))
    finally:
        env.close()
    assert [episode[0][0] for episode in remote] == ["zero", "paid"]
    for a, b in zip(remote, here, strict=True):
        for (map_a, obs_a, reward_a), (map_b, obs_b, reward_b) in zip(a, b, strict=True):
            assert map_a == map_b and np.array_equal(obs_a, obs_b) and reward_a == reward_b
    assert any(reward != 0.0 for _, _, reward in remote[1])  # the paid member pays


def _stop_actor(pool: Any, stopped: list[int]) -> None:
    """SIGSTOP the (only) env actor of ``pool``; its pid noted for SIGCONT at the end."""
    stopped.append(pool.pids[0])
    os.kill(stopped[-1], signal.SIGSTOP)


def _resume_and_close(pool: Any, stopped: list[int]) -> None:
    for pid in stopped:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGCONT)
    pool.close()


def test_sigterm_ends_a_wait_on_a_hung_actor_within_seconds(
    ray_cluster: str, short_scenario: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An actor stopped with SIGSTOP, its step awaited for up to 60 s: SIGTERM (after the
    handler that was there ran: train's marks the run as stopping) leaves the answer the grace
    (here 1 s), then the wait ends in one line. Before, it ran to its 60 s."""
    import threading

    import numpy as np

    from drive_rl.errors import UserError
    from drive_rl.traffic.scenario import load_scenario
    from drive_rl.training import ray_pool

    monkeypatch.setattr(ray_pool, "STOP_GRACE_S", 1.0)
    pool = ray_pool.RayPool(load_scenario(short_scenario), 1, wait_limit_s=60.0)
    stopped: list[int] = []
    seen: list[int] = []
    previous = signal.signal(signal.SIGTERM, lambda number, frame: seen.append(number))
    timer = threading.Timer(1.0, os.kill, (os.getpid(), signal.SIGTERM))
    try:
        pool.reset({0: 7})
        _stop_actor(pool, stopped)
        t0 = time.monotonic()
        timer.start()
        with pytest.raises(
            UserError, match=r"stopped by SIGTERM while waiting on env actor\(s\) 0"
        ):
            pool.step(np.array([1]))
        assert time.monotonic() - t0 < 10 and seen == [signal.SIGTERM]
    finally:
        timer.cancel()
        signal.signal(signal.SIGTERM, previous)
        _resume_and_close(pool, stopped)


@pytest.mark.slow  # 15 s: a new actor is placed (a killed one's restart line: by default)
def test_a_hung_actor_is_replaced_after_the_wait_limit_and_a_back_off(
    ray_cluster: str, short_scenario: Path
) -> None:
    """An actor stopped with SIGSTOP does not answer its step within the (here 2 s) wait limit:
    the pool kills it, backs off (1 s after a first failure in a row), places a new actor,
    replays the episode and steps again, as an unbroken pool would; one restart record."""
    import numpy as np

    from drive_rl.traffic.scenario import load_scenario
    from drive_rl.training.local_pool import LocalPool
    from drive_rl.training.ray_pool import RayPool

    scenario = load_scenario(short_scenario)
    pool = RayPool(scenario, 1, wait_limit_s=2.0)
    stopped: list[int] = []
    try:
        pool.reset({0: 7})
        pool.step(np.array([3]))
        _stop_actor(pool, stopped)
        t0 = time.monotonic()
        obs, rewards, *_ = pool.step(np.array([1]))
        assert time.monotonic() - t0 >= 3.0  # the wait limit, then the back-off
        (restart,) = pool.take_restarts()
        assert restart["envs"] == [0] and "did not answer within 2 s" in restart["reason"]
        assert restart["retry_delay_s"] == 1.0 and restart["failures_in_a_row"] == 1
        assert restart["replayed_decisions"] == 1 and pool.pids[0] not in stopped
    finally:
        _resume_and_close(pool, stopped)
    local = LocalPool(scenario, 1)
    try:
        local.reset({0: 7})
        local.step(np.array([3]))
        local_obs, local_rewards, *_ = local.step(np.array([1]))
    finally:
        local.close()
    assert np.array_equal(obs, local_obs) and np.array_equal(rewards, local_rewards)
