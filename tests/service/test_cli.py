"""The command line end to end: a run writes its three outputs; check fails cleanly."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

from herdsman.config import shipped_teams
from herdsman.service.cli import EXIT_BAD_INPUT, EXIT_OK, main

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _small_team() -> Path:
    return shipped_teams()["small"]


def _scouts_on(path: Path, backend: str) -> Path:
    """A team file of two diff-drive scouts on the shipped oval, driven by ``backend``."""
    path.write_text(
        'name = "scouts"\n'
        'course = { file = "oval" }\n'
        "[[groups]]\n"
        'name = "scouts"\n'
        'type = "diff_drive"\n'
        "count = 2\n"
        f"backend = {backend!r}\n"
    )
    return path


def test_run_writes_telemetry_metrics_and_plot(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    code = main(["run", str(_small_team()), "--out", str(out), "--duration", "4", "--seed", "5"])
    assert code == EXIT_OK
    metrics = json.loads((out / "metrics.json").read_text())
    for key in (
        "duration_s",
        "n_robots",
        "real_time_factor",
        "collisions",
        "path_outside_fraction",
        "speed_error_mean_m_s",
        "robots",
    ):
        assert key in metrics, key
    assert metrics["duration_s"] == pytest.approx(4.0)
    assert metrics["seed"] == 5
    assert metrics["n_robots"] == len(metrics["robots"]) >= 1
    assert metrics["real_time_factor"] > 0
    assert all(robot["distance_m"] > 0.5 for robot in metrics["robots"])
    assert (out / "run.png").read_bytes()[:8] == PNG_SIGNATURE

    with (out / "telemetry.mcap").open("rb") as stream:
        topics: dict[str, int] = {}
        last_robots: dict[str, object] = {}
        for _, channel, message in make_reader(stream).iter_messages():
            topics[channel.topic] = topics.get(channel.topic, 0) + 1
            if channel.topic == "/herdsman/robots":
                last_robots = json.loads(message.data)
    assert topics["/herdsman/team"] == 1
    # telemetry at telemetry_hz over the run (the small team logs at 10 Hz)
    assert topics["/herdsman/robots"] == pytest.approx(40, abs=1)
    assert topics["/herdsman/poses"] == topics["/herdsman/robots"]
    assert len(last_robots["x_m"]) == metrics["n_robots"]  # type: ignore[arg-type]

    printed = capsys.readouterr()
    assert "metrics" in printed.out
    assert "Traceback" not in printed.err


def test_check_accepts_every_shipped_team(capsys: pytest.CaptureFixture[str]) -> None:
    for name, path in shipped_teams().items():
        assert main(["check", str(path)]) == EXIT_OK, name
    assert "ok:" in capsys.readouterr().out


def test_check_on_a_bad_file_fails_cleanly(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(
        'name = "bad"\n'
        'course = { file = "oval" }\n'
        "[[groups]]\n"
        'name = "scouts"\n'
        'type = "diff_drive"\n'
        "count = -2\n"
    )
    assert main(["check", str(bad)]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert str(bad) in err
    assert "scouts" in err
    assert "count" in err
    assert "Traceback" not in err


def test_unknown_backend_is_reported_with_the_group_and_known_backends(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = _scouts_on(tmp_path / "backend.toml", "warp-drive")
    assert main(["run", str(bad), "--out", str(tmp_path / "r")]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "scouts" in err
    assert "backend" in err
    assert "'sim'" in err
    assert not (tmp_path / "r").exists()


def test_console_script_reports_a_missing_file_without_traceback(tmp_path: Path) -> None:
    missing = tmp_path / "nope.toml"
    done = subprocess.run(
        [sys.executable, "-m", "herdsman.service.cli", "check", str(missing)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == EXIT_BAD_INPUT
    assert str(missing) in done.stderr
    assert "Traceback" not in done.stderr


def test_progress_prints_plain_lines_when_not_a_terminal(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["run", str(_small_team()), "--out", str(tmp_path / "r"), "--duration", "2"]) == 0
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("progress")]
    assert 5 <= len(lines) <= 11
    assert lines[-1].startswith("progress 100%")
    assert "\r" not in err


def test_check_names_the_group_whose_backend_options_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "options.toml"
    bad.write_text(
        'name = "bad"\n'
        'course = { file = "oval" }\n'
        "[[groups]]\n"
        'name = "herd"\n'
        'type = "diff_drive"\n'
        "count = 2\n"
        "[[groups]]\n"
        'name = "noisy"\n'
        'type = "diff_drive"\n'
        "count = 2\n"
        "options = { velocity_noise = 0.1 }\n"
    )
    assert main(["check", str(bad)]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "group 'noisy': key 'options" in err  # 'options' or the option's own key
    assert "velocity_noise_std_m_s" in err  # what is allowed


def test_a_shipped_team_can_be_named_instead_of_a_path(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["check", "split_rejoin"]) == EXIT_OK
    assert main(["check", "no_such_team"]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "no shipped team of that name" in err
    assert "twisting_obstacles" in err  # the names that exist


def test_a_bad_thread_setting_is_refused_before_the_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("HERDSMAN_THREADS", "two")
    assert main(["run", str(_small_team()), "--out", str(tmp_path / "r")]) == EXIT_BAD_INPUT
    assert "HERDSMAN_THREADS must be 'auto' or a whole number" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
    with pytest.raises(SystemExit):
        main(["run", str(_small_team()), "--threads", "0"])
    assert "--threads: must be 1 or more" in capsys.readouterr().err


def test_one_thread_runs_the_team(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from herdsman.controller.navigation import set_threads, split_threads

    monkeypatch.setenv("HERDSMAN_THREADS", "auto")
    args = ["run", str(_small_team()), "--out", str(tmp_path / "r"), "--duration", "1"]
    try:
        assert main([*args, "--threads", "1"]) == EXIT_OK
        assert split_threads() == 1
    finally:
        set_threads(None)


def test_the_help_names_the_variable_navigation_reads() -> None:
    from herdsman.controller.navigation import THREADS_ENVIRONMENT_VARIABLE
    from herdsman.service import cli

    assert cli._THREADS_VARIABLE == THREADS_ENVIRONMENT_VARIABLE


# Imported by a backend, a run's outputs or a bus: never by --help, teams or check.
_HEAVY = (
    "mujoco",
    "matplotlib",
    "foxglove",
    "serial",
    "can",
    "pymodbus",
    "herdsman.sim_backend.reduced_order",
    "herdsman.sim_backend.articulated",
    "herdsman.sim_backend.emulated_hardware",
    "herdsman.service.run",
)


def _modules_after(*argv: str) -> set[str]:
    """The modules a fresh interpreter holds after running ``herdsman ARGV``."""
    script = (
        "import contextlib, io, sys\n"
        "from herdsman.service.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
        f"    code = main({list(argv)!r})\n"
        "print(' '.join(sorted(sys.modules)))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120, check=True
    )
    return set(done.stdout.split())


def _heavy(modules: set[str]) -> list[str]:
    return sorted(m for m in modules if m in _HEAVY or m.startswith(tuple(f"{h}." for h in _HEAVY)))


def test_help_imports_neither_the_configuration_nor_the_controllers() -> None:
    modules = _modules_after("--help")
    assert not {"herdsman.config", "numba", "pydantic", "numpy"} & modules
    assert _heavy(modules) == []


@pytest.mark.parametrize("team", ["small", "default", "turtles_dynamixel"])
def test_check_imports_no_backend_engine_bus_library_or_plotting(team: str) -> None:
    assert _heavy(_modules_after("check", team)) == []


def test_check_reports_a_backend_whose_module_is_not_installed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from herdsman.controller.hal.registry import register_backend, unregister_backend

    team = _scouts_on(tmp_path / "missing.toml", "warp-drive")
    register_backend("warp-drive", "herdsman_missing_module_for_test.plant:Plant")
    try:
        assert main(["check", str(team)]) == EXIT_BAD_INPUT
    finally:
        unregister_backend("warp-drive")
    err = capsys.readouterr().err
    assert "group 'scouts': key 'backend'" in err
    assert "module 'herdsman_missing_module_for_test.plant' is missing" in err
