"""Run folders (lock, --force) and the memory estimate, without a run."""

from __future__ import annotations

import os
from pathlib import Path
from types import SimpleNamespace
from typing import cast

import numpy as np
import pytest

from herdsman.config import load_team, shipped_teams
from herdsman.controller.runtime.loop import CycleRecord
from herdsman.service.plot import TrajectoryRecorder
from herdsman.service.resources import (
    ResourceError,
    available_memory_bytes,
    check_memory,
    estimate_memory,
    format_bytes,
    parse_bytes,
)
from herdsman.service.run_folder import LOCK_FILE, RUN_OUTPUTS, RunFolder, RunFolderError


def test_a_held_folder_is_refused_and_released_on_exit(tmp_path: Path) -> None:
    out = tmp_path / "a" / "b"
    with RunFolder(out) as first:
        assert (out / LOCK_FILE).read_text() == f"{os.getpid()}\n"
        with pytest.raises(RunFolderError, match=rf"in use by another run \(pid {os.getpid()}\)"):
            RunFolder(out, force=True).acquire()
        assert first.path == out
    assert not (out / LOCK_FILE).exists()
    with RunFolder(out):  # free again
        pass


def test_earlier_outputs_are_refused_or_removed_with_force(tmp_path: Path) -> None:
    for name in RUN_OUTPUTS:
        (tmp_path / name).write_text("old")
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(RunFolderError, match="already holds a run") as refused:
        RunFolder(tmp_path).acquire()
    assert str(tmp_path) in str(refused.value)
    assert all((tmp_path / name).exists() for name in RUN_OUTPUTS)
    with RunFolder(tmp_path, force=True):
        assert not any((tmp_path / name).exists() for name in RUN_OUTPUTS)
    assert (tmp_path / "notes.txt").read_text() == "mine"  # only a run's own files go


def test_a_stale_lock_file_is_taken_over(tmp_path: Path) -> None:
    (tmp_path / LOCK_FILE).write_text("999999\n")  # left by a killed run: no one holds it
    with RunFolder(tmp_path):
        assert (tmp_path / LOCK_FILE).read_text() == f"{os.getpid()}\n"


def test_the_estimate_grows_with_robots_and_duration() -> None:
    small = load_team(shipped_teams()["small"])
    base = estimate_memory(small)
    more = estimate_memory(
        small.model_copy(update={"groups": [small.groups[0].model_copy(update={"count": 3000})]})
    )
    longer = estimate_memory(small.with_overrides(duration_s=1e6, seed=None))
    assert more.total_bytes > base.total_bytes + 3000 * 10_000
    assert longer.history_bytes > 1000 * base.history_bytes
    assert longer.fixed_bytes == base.fixed_bytes


def test_check_memory_uses_the_given_limit_and_names_what_to_change() -> None:
    small = load_team(shipped_teams()["small"])
    assert check_memory(small, limit_bytes=1e9).total_bytes < 1e9
    with pytest.raises(ResourceError, match=r"may use 1 kB \(--memory-limit\); use fewer robots"):
        check_memory(small, limit_bytes=1000)
    huge = small.with_overrides(duration_s=1e12, seed=None)
    with pytest.raises(ResourceError, match=r"use duration_s at most [0-9.e+]+$"):
        check_memory(huge, limit_bytes=4e9)


def test_available_memory_is_read_from_meminfo() -> None:
    available = available_memory_bytes()
    if not Path("/proc/meminfo").exists():
        assert available is None
    else:
        assert available is not None
        assert available > 0


def test_sizes_parse_and_print() -> None:
    assert parse_bytes("512M") == 512e6
    assert parse_bytes("4G") == 4e9
    assert parse_bytes("2.5GB") == 2.5e9
    assert parse_bytes("1000") == 1000
    for bad in ("", "-1G", "lots", "inf"):
        with pytest.raises(ValueError, match="size"):
            parse_bytes(bad)
    assert format_bytes(18.2e9) == "18.2 GB"
    assert format_bytes(12) == "12 B"


def _sample(index: int, n_robots: int) -> CycleRecord:
    xy = np.full((n_robots, 2), float(index))
    state = SimpleNamespace(position_xy_m=xy, health=np.zeros(n_robots, dtype=np.int8))
    return cast(CycleRecord, SimpleNamespace(index=index, state=state))


def test_plotted_tracks_stay_bounded_however_long_the_run() -> None:
    spec = load_team(shipped_teams()["small"])
    from herdsman.service.assembly import assemble

    team = assemble(spec)
    recorder = TrajectoryRecorder(team.spec, cycles_per_sample=10, max_samples=8)
    for index in range(1000):
        recorder.on_cycle(_sample(index, team.spec.n_robots))
    xy = recorder.xy_m
    assert xy.shape[0] <= 8
    # the kept samples are evenly spaced from the start: every 160th cycle
    assert xy[:, 0, 0].tolist() == [float(i) for i in range(0, 1000, 160)]
    short = TrajectoryRecorder(team.spec, cycles_per_sample=10)
    for index in range(1000):
        short.on_cycle(_sample(index, team.spec.n_robots))
    assert short.xy_m[:, 0, 0].tolist() == [float(i) for i in range(0, 1000, 10)]
