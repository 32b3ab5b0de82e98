"""The leak checks the whole suite relies on must themselves catch a leak."""

from __future__ import annotations

import os
import threading
from pathlib import Path

from tests.contract.leaks import leaked_fds, leaked_threads, open_fds


def test_a_thread_left_running_is_reported_and_a_finished_one_is_not() -> None:
    before = set(threading.enumerate())
    release = threading.Event()
    worker = threading.Thread(target=release.wait, name="leaky-bus-reader", daemon=True)
    worker.start()
    try:
        assert leaked_threads(before, grace_s=0.05) == ["leaky-bus-reader"]
    finally:
        release.set()
        worker.join(timeout=5.0)
    assert leaked_threads(before) == []


def test_the_process_wide_navigation_worker_is_allowed() -> None:
    before = set(threading.enumerate())
    release = threading.Event()
    worker = threading.Thread(target=release.wait, name="herdsman-nav_0", daemon=True)
    worker.start()
    try:
        assert leaked_threads(before, grace_s=0.05) == []
    finally:
        release.set()
        worker.join(timeout=5.0)


def test_a_descriptor_left_open_is_reported_with_its_target(tmp_path: Path) -> None:
    before = open_fds()
    path = tmp_path / "left-open.log"
    fd = os.open(path, os.O_CREAT | os.O_WRONLY)
    try:
        assert leaked_fds(before, grace_s=0.05) == [f"fd {fd} -> {path}"]
    finally:
        os.close(fd)
    assert leaked_fds(before, grace_s=0.05) == []


def test_a_pipe_closed_in_time_is_not_a_leak() -> None:
    before = open_fds()
    read_fd, write_fd = os.pipe()
    os.close(read_fd)
    os.close(write_fd)
    assert leaked_fds(before, grace_s=0.05) == []


def test_a_font_held_by_the_plotting_font_cache_is_allowed(tmp_path: Path) -> None:
    before = open_fds()
    font = tmp_path / "DejaVuSans.ttf"
    font.write_bytes(b"")
    fd = os.open(font, os.O_RDONLY)
    try:
        assert leaked_fds(before, grace_s=0.05) == []
    finally:
        os.close(fd)
