"""``drive-rl scenario`` for SUMO scenarios, through the real CLI (in this process: what these
tests check is what the command prints and returns, not the process boundary).

Every bad input of the issue gives one line on stderr naming the file (and line where there is
one), exit code 2, no traceback, and nothing written anywhere but the cache folder.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from conftest import REPO, main_cli

DATA = Path(__file__).resolve().parent / "data"
BAD = DATA / "sumo_bad"


@pytest.fixture
def cli():
    return main_cli


# case folder -> what the one-line message must say
BAD_CASES = {
    "malformed_xml": "traffic.rou.xml line 4 column 1: malformed XML",
    "missing_file": "sumo.routes[0]: no such file",
    "unknown_edge": "traffic.rou.xml line 3: route 'detour' uses unknown edge 'nowhere'",
    "disconnected_route": "the ego's route is not connected: no connection from edge 'ab' to "
    "'island'",
    "entity_bomb": "traffic.rou.xml line 2: a <!DOCTYPE> or entity declaration is refused",
    "external_entity": "traffic.rou.xml line 2: a <!DOCTYPE> or entity declaration is refused",
    "path_escape": "sumo.routes[0]: path '../outside.rou.xml' leaves the scenario folder",
    "sumocfg_escape": "run.sumocfg line 4: route-files: path '../outside.rou.xml' leaves the "
    "scenario folder",
    "negative_duration": "episode.duration_s: -5.0 is out of range",
    "sumo_rejects": "sumo: Invalid departure time for vehicle 'late'",
    "additional_output": "detectors.add.xml line 2: <edgeData> writes the file",
    "extra_args_output": "sumo.extra_args[2]: '--tripinfo-output' is refused",
    "never_green": "red.add.xml: traffic light 'j' (program 'always_red') is never green for "
    "the ego's route from edge 'a_j' to 'j_b'",
    "missing_ego_edge": "sumo.ego_edges: unknown edge 'j_x'",
    "demand_after_window": "no vehicle departs between t = 0 s and 90 s (sumo.begin_s + "
    "warmup_s + episode.duration_s); the demand in traffic.rou.xml starts at t = 23512 s",
}


def _tree(root: Path) -> dict[str, tuple[int, int]]:
    return {
        str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns)
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_input_is_one_line_exit_2(case, cli, tmp_path):
    before = _tree(DATA)
    work = tmp_path / "work"
    work.mkdir()
    env = {"DRIVE_RL_CACHE": str(tmp_path / "cache"), "HOME": str(tmp_path / "home")}
    done = cli("scenario", "check", str(BAD / case), cwd=work, env=env)
    assert done.returncode == 2, (done.stdout, done.stderr)
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert "Traceback" not in done.stderr
    assert lines[0].startswith("drive-rl: error: ")
    assert BAD_CASES[case] in lines[0]
    if case != "negative_duration":
        assert "/" + case + "/" in lines[0]  # names the file of that scenario
    # Nothing written: not in the fixtures, not in the working directory, not in HOME.
    assert _tree(DATA) == before
    assert list(work.iterdir()) == []
    assert not (tmp_path / "home").exists()


def test_output_options_of_a_sumocfg_are_dropped(cli, tmp_path):
    done = cli(
        "scenario",
        "check",
        str(DATA / "sumo_outputs"),
        cwd=tmp_path,
        env={"DRIVE_RL_CACHE": str(tmp_path / "cache")},
    )
    assert done.returncode == 0, done.stderr
    assert "left out of run.sumocfg: tripinfo-output, fcd-output, log" in done.stdout
    assert not (DATA.parent / "leaked-tripinfo.xml").exists()
    assert not (DATA.parent / "leaked.log").exists()
    assert not Path("/tmp/drive-rl-leaked-fcd.xml").exists()
    assert list(tmp_path.iterdir()) == [tmp_path / "cache"] or not list(tmp_path.iterdir())


SHIPPED_SIGNALS = {
    "sumo-highway": 0,
    "sumo-onramp": 0,
    "sumo-workzone": 0,
    "sumo-arterial": 3,
    "sumo-grid": 4,
}


@pytest.mark.parametrize("name", sorted(SHIPPED_SIGNALS))
def test_shipped_sumo_scenarios_pass_check(name, cli, tmp_path):
    done = cli("scenario", "check", name, env={"DRIVE_RL_CACHE": str(tmp_path / "cache")})
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith(f"ok: {name} ")
    signals = SHIPPED_SIGNALS[name]
    assert f" {signals} traffic light{'' if signals == 1 else 's'};" in done.stdout
    entering = re.search(r"; (\d+) vehicles on the road when the ego enters", done.stdout)
    assert entering and int(entering.group(1)) >= 20  # a warm-up that fills the road


def test_check_reports_traffic_from_a_late_begin_time(cli, tmp_path):
    done = cli(
        "scenario",
        "check",
        str(DATA / "sumo_late_begin"),
        env={"DRIVE_RL_CACHE": str(tmp_path / "cache")},
    )
    assert done.returncode == 0, done.stderr
    assert "from t = 23500 s without error" in done.stdout
    assert "vehicles on the road when the ego enters" in done.stdout


def test_scenario_list_shows_the_sumo_scenarios(cli):
    done = cli("scenario", "list")
    assert done.returncode == 0, done.stderr
    for name in ("sumo-highway", "sumo-onramp", "sumo-workzone"):
        line = next(line for line in done.stdout.splitlines() if line.startswith(name + " "))
        assert " sumo " in line and "invalid" not in line


def test_netconvert_output_is_cached_by_content(cli, tmp_path):
    env = {"DRIVE_RL_CACHE": str(tmp_path / "cache")}
    for _ in range(2):
        done = cli("scenario", "check", "sumo-onramp", env=env)
        assert done.returncode == 0, done.stderr
    nets = list((tmp_path / "cache" / "net").glob("*.net.xml"))
    assert len(nets) == 1


def test_scenario_new_refuses_to_overwrite(cli, tmp_path):
    first = cli("scenario", "new", "road", "--dir", str(tmp_path))
    assert first.returncode == 0, first.stderr
    toml = (tmp_path / "road" / "scenario.toml").read_text()
    again = cli("scenario", "new", "road", "--dir", str(tmp_path), "--lanes", "4")
    assert again.returncode == 2
    assert "already has" in again.stderr and "--force" in again.stderr
    assert (tmp_path / "road" / "scenario.toml").read_text() == toml
    bad = cli("scenario", "new", "road2", "--dir", str(tmp_path), "--lanes", "0")
    assert bad.returncode == 2 and "--lanes 0 is out of range" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1


def test_option_filters_and_sumo_error_parsing():
    from drive_rl.config import SumoSection
    from drive_rl.errors import ScenarioError
    from drive_rl.traffic.sumo_files import check_extra_args, first_sumo_error, is_output_option

    assert not is_output_option("time-to-teleport")  # "port" inside a word is not an output
    for name in (
        "tripinfo-output",
        "fcd-output.geo",
        "log",
        "message-log",
        "save-state.times",
        "output-prefix",
        "remote-port",
        "netstate-dump",
    ):
        assert is_output_option(name), name
    assert check_extra_args(SumoSection(extra_args=("--time-to-teleport", "5")), Path("s")) == (
        "--time-to-teleport",
        "5",
    )
    for refused in ("--tripinfo-output=x.xml", "--weight-files", "-n", "--seed=3"):
        with pytest.raises(ScenarioError, match="refused"):
            check_extra_args(SumoSection(extra_args=(refused,)), Path("s"))
    output = (
        "Warning: something\nError: unterminated start tag 'vehicle'\n In file 'a.rou.xml'\n"
        " At line/column 5/1.\n\nQuitting (on error).\n"
    )
    assert first_sumo_error(output) == "a.rou.xml line 5 column 1: unterminated start tag 'vehicle'"


def test_a_new_scenario_is_found_by_its_name(cli, tmp_path):
    """`scenario new NAME` writes ./scenarios/NAME; check, list and train then take NAME, and the
    run keeps the absolute path, so it resumes from another directory."""
    done = cli("scenario", "new", "my-road", "--length-m", "600", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "drive-rl scenario check my-road" in done.stdout
    check = cli("scenario", "check", "my-road", cwd=tmp_path)
    assert check.returncode == 0, check.stderr
    listed = cli("scenario", "list", cwd=tmp_path)
    lines = listed.stdout.splitlines()
    assert any(line.startswith("my-road ") and " sumo " in line for line in lines)
    run = tmp_path / "run"
    train = cli(
        "train", "--scenario", "my-road", "--steps", "12", "--out", str(run), "--no-progress",
        "--eval-episodes", "1", "--set", "hidden=[16]", "--set", "learning_starts=4", cwd=tmp_path,
    )  # fmt: skip
    assert train.returncode == 0, train.stderr
    scenario_file = str((tmp_path / "scenarios" / "my-road" / "scenario.toml").resolve())
    assert scenario_file in (run / "config.toml").read_text()
    resumed = cli("train", "--resume", str(run), "--steps", "16", "--no-progress")  # repo cwd
    assert resumed.returncode == 0, resumed.stderr
    unknown = cli("scenario", "check", "no-such-road", cwd=tmp_path)
    assert unknown.returncode == 2 and "none by that name in ./scenarios/" in unknown.stderr


def test_many_route_files_reach_sumo_without_the_command_line_limit(cli, tmp_path):
    """600 route files with long paths: one ``--route-files`` argument of about 140 KB, which
    Linux refuses (``OSError: [Errno 7] Argument list too long``, a traceback, before); the
    lists now go to SUMO in a configuration file."""
    import shutil

    folder = tmp_path / "many"
    shutil.copytree(REPO / "scenarios" / "sumo-highway", folder)
    nested = folder / ("d" * 120)
    nested.mkdir()
    names = []
    for i in range(600):
        (nested / f"{'r' * 90}-{i:04d}.rou.xml").write_text("<routes/>\n")
        names.append(f"{nested.name}/{'r' * 90}-{i:04d}.rou.xml")
    assert len(",".join(str(folder / n) for n in names)) > 131072  # Linux's MAX_ARG_STRLEN
    toml = folder / "scenario.toml"
    listed = ", ".join(f'"{n}"' for n in ["traffic.rou.xml", *names])
    text = toml.read_text().replace('routes = ["traffic.rou.xml"]', f"routes = [{listed}]")
    toml.write_text(text)
    done = cli("scenario", "check", str(folder), env={"DRIVE_RL_CACHE": str(tmp_path / "cache")})
    assert done.returncode == 0, done.stderr
    assert "sumo ran 50 s of traffic from t = 0 s without error" in done.stdout


def test_check_says_which_large_file_it_reads(cli, tmp_path, monkeypatch):
    """A 200 MB route file kept ``scenario check`` silent for minutes: each file from
    ``LARGE_XML_BYTES`` on is announced (the limit lowered here, not the file made large)."""
    import drive_rl.traffic.sumo_files as sumo_files

    monkeypatch.setattr(sumo_files, "LARGE_XML_BYTES", 1000)
    done = cli("scenario", "check", "sumo-highway", env={"DRIVE_RL_CACHE": str(tmp_path)})
    assert done.returncode == 0, done.stderr
    assert re.search(r"^reading traffic\.rou\.xml \(\d+ MB\) \.\.\.$", done.stderr, re.M)
