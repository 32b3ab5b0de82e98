"""Telemetry lost when a run is killed: ``kill -9`` of real ``herdsman run`` processes.

Each of ``--kills`` paced runs (``--realtime``, so plant time follows the wall clock) is
killed at a random moment, then its ``telemetry.mcap`` is read with the standard MCAP
reader, ``mcap.reader.make_reader(f).iter_messages()``. Per kill:

* ``lost_s``: wall time between the kill and the last readable robot sample. The wall time
  of plant time 0 is estimated while the run goes, from the earliest moment a sample is
  seen in the file (late by the polling period and one read at most, so ``lost_s`` may be
  low by that much);
* ``lost_samples``: robot samples (one per telemetry tick) logged up to the kill but not
  readable;
* ``lost_share``: robot samples logged up to the kill but not readable, over those logged;
* ``readable``: 1 if the standard reader read the file, 0 if it raised.

One JSON line per figure with ``name``, ``min``, ``median``, ``max``, the kills' count, the
team and ``machine``.

Run: ``python benchmarks/telemetry_loss.py [--kills 10] [--team small] [--seed 1]``
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from random import Random
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from machine import describe_machine
from mcap.reader import make_reader

from herdsman.config import load_team, shipped_teams

POLL_PERIOD_S = 0.05
START_TIMEOUT_S = 90.0


def _robot_times_s(path: Path) -> list[float]:
    with path.open("rb") as stream:
        return [
            json.loads(message.data)["time_s"]
            for _, _, message in make_reader(stream).iter_messages(topics=["/herdsman/robots"])
        ]


def kill_once(
    team: Path, folder: Path, *, run_for_s: float, telemetry_hz: float
) -> dict[str, float]:
    """Run ``team`` paced, kill it ``run_for_s`` after its first sample, measure the loss.

    Returns:
        ``lost_s``, ``lost_samples``, ``lost_share`` and ``readable`` of this kill (see the
        module docstring).

    Raises:
        RuntimeError: the run ended or wrote no telemetry before it was killed.
    """
    path = folder / "telemetry.mcap"
    command = [sys.executable, "-m", "herdsman", "run", str(team), "--out", str(folder)]
    process = subprocess.Popen(
        [*command, "--duration", "600", "--realtime"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        start_wall_s = math.inf  # wall time of plant time 0, estimated from above
        first_seen_s = math.inf
        deadline_s = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline_s:
            if process.poll() is not None:
                raise RuntimeError(f"the run ended early (exit code {process.returncode})")
            try:
                times = _robot_times_s(path) if path.exists() else []
            except Exception:  # read while a commit moves the file's end: try again
                times = []
            now_s = time.monotonic()  # after the read: each sample was in the file by then
            if times:
                start_wall_s = min(start_wall_s, now_s - times[-1])
                first_seen_s = min(first_seen_s, now_s)
                if now_s - first_seen_s >= run_for_s:
                    break
            time.sleep(POLL_PERIOD_S)
        else:
            raise RuntimeError(f"no telemetry within {START_TIMEOUT_S} s")
        os.kill(process.pid, signal.SIGKILL)
        kill_wall_s = time.monotonic()
        process.wait(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(timeout=30)
    plant_at_kill_s = kill_wall_s - start_wall_s
    logged = math.floor(plant_at_kill_s * telemetry_hz) + 1
    try:
        times = _robot_times_s(path)
    except Exception:  # the file is not readable: everything is lost
        return {
            "lost_s": plant_at_kill_s,
            "lost_samples": logged,
            "lost_share": 1.0,
            "readable": 0.0,
        }
    return {
        "lost_s": plant_at_kill_s - (times[-1] if times else 0.0),
        "lost_samples": max(0, logged - len(times)),
        "lost_share": max(0.0, (logged - len(times)) / logged),
        "readable": 1.0,
    }


def measure(*, kills: int, team: str, seed: int) -> list[dict[str, Any]]:
    """Kill ``kills`` runs of a shipped team at random moments; one row per figure."""
    team_path = shipped_teams()[team]
    telemetry_hz = load_team(team_path).rates.telemetry_hz
    random = Random(seed)
    per_kill: list[dict[str, float]] = []
    with tempfile.TemporaryDirectory(prefix="telemetry-loss-") as scratch:
        for kill in range(kills):
            per_kill.append(
                kill_once(
                    team_path,
                    Path(scratch) / f"run{kill}",
                    run_for_s=random.uniform(0.5, 4.0),
                    telemetry_hz=telemetry_hz,
                )
            )
    machine = describe_machine()
    rows = []
    for name in ("lost_s", "lost_samples", "lost_share", "readable"):
        values = [figures[name] for figures in per_kill]
        rows.append(
            {
                "name": f"telemetry_{name}",
                "min": round(min(values), 4),
                "median": round(statistics.median(values), 4),
                "max": round(max(values), 4),
                "kills": kills,
                "team": team,
                "machine": machine,
            }
        )
    return rows


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Parse arguments, measure, print one JSON line per figure and return the rows."""
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--kills", type=int, default=10)
    parser.add_argument("--team", default="small", help="a shipped team (see 'herdsman teams')")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)
    rows = measure(kills=args.kills, team=args.team, seed=args.seed)
    for row in rows:
        print(json.dumps(row), flush=True)
    return rows


if __name__ == "__main__":
    main()
