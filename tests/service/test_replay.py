"""``herdsman replay``: a run's and a session's figures from their telemetry, and bad files.

The tolerances against a run's own ``metrics.json`` are the module docstring's table of
:mod:`herdsman.service.replay`: the shipped small team samples telemetry at its navigation
rate, so the averaged figures are the same samples (equal up to the log's rounding); the
distance is chorded between samples and ends one telemetry period early.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import pytest
from mcap.writer import Writer

from herdsman.config import load_team, shipped_teams
from herdsman.service.assembly import assemble
from herdsman.service.cli import EXIT_BAD_INPUT, EXIT_OK, main
from herdsman.service.operation.session import ServiceSession
from herdsman.service.replay import replay_telemetry

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
ROUNDING = 2e-4  # the log keeps 4 decimals of speeds; the run's figures are rounded to 4-5


@pytest.fixture(scope="module")
def small_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 3 s run of the shipped small team: its run folder."""
    out = tmp_path_factory.mktemp("replay") / "run"
    assert main(["run", "small", "--duration", "3", "--out", str(out)]) == EXIT_OK
    return out


def _replayed(mcap: Path, out: Path) -> dict[str, Any]:
    assert main(["replay", str(mcap), "--out", str(out)]) == EXIT_OK
    assert (out / "run.png").read_bytes()[:8] == PNG_SIGNATURE
    summary: dict[str, Any] = json.loads((out / "metrics.json").read_text())
    return summary


def test_a_replayed_run_agrees_with_the_metrics_it_wrote(small_run: Path, tmp_path: Path) -> None:
    run = json.loads((small_run / "metrics.json").read_text())
    replayed = _replayed(small_run / "telemetry.mcap", tmp_path / "replay")
    assert replayed["replay"]["kind"] == "run"
    assert replayed["replay"]["recovered"] is False
    assert replayed["replay"]["notes"] == []
    telemetry_period_s = 1.0 / run["rates"]["telemetry_hz"]
    assert replayed["replay"]["telemetry_hz"] == pytest.approx(run["rates"]["telemetry_hz"])
    for key in ("team", "backend", "n_robots", "collisions", "robots_faulted", "course"):
        assert replayed[key] == run[key], key
    for key in (
        "speed_mean_m_s",
        "speed_error_mean_m_s",
        "nominal_speed_error_mean_m_s",
        "path_outside_fraction",
    ):
        assert replayed[key] == pytest.approx(run[key], abs=ROUNDING), key
    assert replayed["duration_s"] == pytest.approx(run["duration_s"] - telemetry_period_s)
    fastest_m_s = 1.5 * run["nominal_speed_m_s"]
    for mine, theirs in zip(replayed["robots"], run["robots"], strict=True):
        assert mine["name"] == theirs["name"]
        assert mine["health"] == theirs["health"] == "ok"
        assert mine["progress_m"] == pytest.approx(theirs["progress_m"], abs=1e-3)
        assert mine["laps"] == pytest.approx(theirs["laps"], abs=1e-4)
        for key in ("speed_mean_m_s", "speed_error_mean_m_s", "path_outside_fraction"):
            assert mine[key] == pytest.approx(theirs[key], abs=ROUNDING), key
        # Shorter, by at most the last telemetry period's travel and a chord's shortfall.
        assert theirs["distance_m"] - fastest_m_s * telemetry_period_s - 0.01 <= mine["distance_m"]
        assert mine["distance_m"] <= theirs["distance_m"] + 1e-3
        assert mine["collisions"] == theirs["collisions"]


def test_the_default_folder_is_beside_the_file_and_leaves_the_run_outputs_alone(
    small_run: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    before = (small_run / "metrics.json").read_bytes()
    assert main(["replay", str(small_run / "telemetry.mcap")]) == EXIT_OK
    assert (small_run / "replay" / "metrics.json").exists()
    assert (small_run / "metrics.json").read_bytes() == before
    printed = capsys.readouterr().out
    assert "replayed run of team 'small': 3 robots" in printed
    assert str(small_run / "replay" / "run.png") in printed


def test_a_service_session_replays_with_its_operator_events(tmp_path: Path) -> None:
    team = assemble(load_team(shipped_teams()["small"]))
    session = ServiceSession(team, tmp_path / "session")
    session.start()
    try:
        time.sleep(0.3)  # disarmed first: those samples must not count
        session.arm(operator="ana")
        time.sleep(2.0)
    finally:
        session.close()
    replayed = _replayed(tmp_path / "session" / "telemetry.mcap", tmp_path / "replay")
    info = replayed["replay"]
    assert info["kind"] == "service session"
    kinds = [event["kind"] for event in replayed["operator_events"]]
    assert kinds[:2] == ["service", "arm"]
    assert replayed["operator_events"][1]["message"] == "armed by ana"
    # Armed until the file's end, and only the armed samples count.
    assert 1.0 < info["armed_s"] <= replayed["duration_s"]
    assert 0 < info["samples_counted"] < info["samples"]
    assert replayed["speed_mean_m_s"] > 0.2
    for robot in replayed["robots"]:
        assert robot["distance_m"] > 0.3
        assert robot["progress_m"] > 0.3
        assert robot["health"] == "ok"


# --- the figures' definitions on a file written here ------------------------------------------

_COURSE = {
    "name": "straight",
    "closed": False,
    "half_width_m": 5.0,
    "points_m": [[0.0, 0.0, 0.0], [50.0, 0.0, 0.0]],
    "length_m": 50.0,
}


def _write_telemetry(
    path: Path,
    samples: list[tuple[float, list[tuple[float, float]]]],
    *,
    radius_m: float | None,
    contacts: list[int] | None = None,
    team: bool = True,
) -> Path:
    """A telemetry file of two robots on a straight course, written with the mcap writer.

    Each sample is ``(time_s, [(x_m, y_m) per robot])``; speed 1 m/s, desired 1.2 m/s.
    """
    robot: dict[str, Any] = {"group": "pair", "type": "diff_drive", "model": "diff_drive"}
    if radius_m is not None:
        robot["radius_m"] = radius_m
    description = {
        "team": "pair",
        "backend": "sim",
        "robots": [{"name": "a", **robot}, {"name": "b", **robot}],
        "course": _COURSE,
        "nominal_speed_m_s": 1.0,
        "rates": {"navigation_hz": 10.0, "control_hz": 100.0, "telemetry_hz": 10.0},
    }
    with path.open("wb") as stream:
        writer = Writer(stream)
        writer.start()
        schema = writer.register_schema("herdsman.Object", "jsonschema", b'{"type":"object"}')
        channels = {
            topic: writer.register_channel(topic, "json", schema)
            for topic in ("/herdsman/team", "/herdsman/robots", "/herdsman/cycle")
            if team or topic != "/herdsman/team"
        }
        if team:
            writer.add_message(
                channels["/herdsman/team"],
                log_time=0,
                data=json.dumps(description).encode(),
                publish_time=0,
            )
        for index, (time_s, xy) in enumerate(samples):
            log_time = round(time_s * 1e9)
            sample = {
                "time_s": time_s,
                "x_m": [p[0] for p in xy],
                "y_m": [p[1] for p in xy],
                "yaw_rad": [0.0, 0.0],
                "speed_m_s": [1.0, 1.0],
                "desired_heading_rad": [0.0, 0.0],
                "desired_speed_m_s": [1.2, 1.2],
                "health": [0, 0],
            }
            writer.add_message(
                channels["/herdsman/robots"],
                log_time=log_time,
                data=json.dumps(sample).encode(),
                publish_time=log_time,
            )
            if contacts is not None:
                cycle = {"time_s": time_s, "contacts": contacts[index]}
                writer.add_message(
                    channels["/herdsman/cycle"],
                    log_time=log_time,
                    data=json.dumps(cycle).encode(),
                    publish_time=log_time,
                )
        writer.finish()
    return path


# b approaches a, touches for two samples, parts, touches again: two contact events.
_GAPS_M = [2.0, 0.5, 0.4, 1.0, 0.3, 2.0]


def _pair_samples(*, b_y_m: float = 0.0) -> list[tuple[float, list[tuple[float, float]]]]:
    return [
        (0.1 * k, [(10.0 + 0.1 * k, 0.0), (10.0 + 0.1 * k + gap, b_y_m)])
        for k, gap in enumerate(_GAPS_M)
    ]


def test_contacts_are_footprint_overlaps_counted_when_they_start(tmp_path: Path) -> None:
    # Radii 0.3: in contact below 0.6 m, so at gaps 0.5, 0.4 (one event) and 0.3 (another).
    path = _write_telemetry(tmp_path / "pair.mcap", _pair_samples(), radius_m=0.3)
    summary = replay_telemetry(path).summary
    assert summary["collisions"] == 2
    assert [robot["collisions"] for robot in summary["robots"]] == [2, 2]
    events = summary["contact_events"]
    assert [event["time_s"] for event in events] == pytest.approx([0.1, 0.4])
    assert events[0]["robots"] == ["a", "b"]
    assert events[0]["x_m"] == pytest.approx(10.1 + 0.25)
    assert summary["speed_error_mean_m_s"] == pytest.approx(0.2)
    assert summary["nominal_speed_error_mean_m_s"] == pytest.approx(0.0)
    assert summary["robots"][0]["progress_m"] == pytest.approx(0.5, abs=1e-6)
    assert summary["robots"][0]["distance_m"] == pytest.approx(0.5, abs=1e-6)
    assert summary["replay"]["notes"] == []


def test_outside_the_edges_counts_the_samples_beyond_the_half_width(tmp_path: Path) -> None:
    path = _write_telemetry(tmp_path / "wide.mcap", _pair_samples(b_y_m=6.0), radius_m=0.3)
    summary = replay_telemetry(path).summary
    assert [robot["path_outside_fraction"] for robot in summary["robots"]] == [0.0, 1.0]
    assert summary["path_outside_fraction"] == pytest.approx(0.5)
    assert summary["collisions"] == 0  # 6 m apart sideways


def test_a_file_without_radii_counts_the_plants_contacts_and_says_so(tmp_path: Path) -> None:
    path = _write_telemetry(
        tmp_path / "old.mcap", _pair_samples(), radius_m=None, contacts=[0, 1, 1, 0, 1, 0]
    )
    summary = replay_telemetry(path).summary
    assert summary["collisions"] == 2
    assert [robot["collisions"] for robot in summary["robots"]] == [None, None]
    assert "no robot radii" in " ".join(summary["replay"]["notes"])
    assert summary["replay"]["contacts_from"].startswith("the plant's contact counts")


# --- bad input --------------------------------------------------------------------------------


def _refused(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    assert main(argv) == EXIT_BAD_INPUT
    printed = capsys.readouterr()
    assert "Traceback" not in printed.err
    return printed.err


def test_a_missing_file_is_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    err = _refused(["replay", str(tmp_path / "nothing.mcap")], capsys)
    assert f"{tmp_path / 'nothing.mcap'}: no such file" in err


def test_a_file_that_is_not_mcap_is_bad_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = tmp_path / "notes.mcap"
    text.write_text("not telemetry at all\n")
    assert "is not an MCAP file" in _refused(["replay", str(text)], capsys)


def test_an_mcap_file_without_the_team_channel_is_not_herdsman_telemetry(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _write_telemetry(tmp_path / "other.mcap", _pair_samples(), radius_m=0.3, team=False)
    err = _refused(["replay", str(path)], capsys)
    assert "is not a herdsman telemetry file: it has no /herdsman/team channel" in err


def test_a_file_cut_off_is_replayed_up_to_its_last_complete_record(
    small_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    whole = (small_run / "telemetry.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole[: len(whole) * 2 // 3])
    summary = _replayed(cut, tmp_path / "replay")
    assert summary["replay"]["recovered"] is True
    notes = " ".join(summary["replay"]["notes"])
    assert "the file is cut off" in notes
    assert f"herdsman recover {cut}" in notes
    full = replay_telemetry(small_run / "telemetry.mcap").summary
    assert 0 < summary["replay"]["samples"] <= full["replay"]["samples"]
    assert "herdsman recover" in capsys.readouterr().out


def test_a_file_cut_off_before_its_first_message_is_bad_input(
    small_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cut = tmp_path / "stub.mcap"
    cut.write_bytes((small_run / "telemetry.mcap").read_bytes()[:40])
    assert "nothing to replay" in _refused(["replay", str(cut)], capsys)


def test_out_that_is_a_file_is_bad_input(
    small_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    taken = tmp_path / "taken"
    taken.write_text("")
    err = _refused(["replay", str(small_run / "telemetry.mcap"), "--out", str(taken)], capsys)
    assert "is a file, not a folder" in err
