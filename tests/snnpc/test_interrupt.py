"""Ctrl-C in a run: one line saying what was kept, no traceback (the workers' neither), resume."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from snnpc.cli import main

pytestmark = pytest.mark.slow


def children(pid: int) -> list[int]:
    """The pids of the live children of process ``pid`` (from Linux's /proc/*/stat)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()  # after "pid (name)"
        except (OSError, IndexError):
            continue  # ended meanwhile
        if int(fields[1]) == pid:  # the parent's pid
            found.append(int(stat.parent.name))
    return found


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads Linux's /proc")
def test_ctrl_c_in_a_pooled_run_says_what_was_kept_and_the_rerun_resumes(tmp_path):
    out = tmp_path / "run"
    command = [sys.executable, "-m", "snnpc.cli", "reproduce", "--quick", "--workers", "2",
               "--no-progress", "--out", str(out)]
    # Its own process group, which the test interrupts as a terminal's Ctrl-C does: the
    # parent and both pool workers get SIGINT.
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, start_new_session=True)
    deadline = time.monotonic() + 120
    # Interrupted once the pool's two workers exist (they ignore SIGINT from their first
    # moment: the pool's initializer) and a second more, into the demonstrations.
    while len(children(process.pid)) < 2:
        assert process.poll() is None and time.monotonic() < deadline, "no pool started"
        time.sleep(0.05)
    time.sleep(1.0)
    os.killpg(process.pid, signal.SIGINT)
    _, stderr = process.communicate(timeout=120)  # the workers end at once; a loaded machine
    assert process.returncode == 130, stderr
    assert "Traceback" not in stderr, stderr
    assert "interrupted" in stderr and "run the same command again to resume" in stderr
    rerun = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    assert (out / "table1.md").exists()


def test_the_command_line_runs_torch_on_one_thread_unless_told(monkeypatch, tmp_path):
    threads = []
    monkeypatch.setattr(torch, "set_num_threads", threads.append)

    def run(args):
        return 0

    monkeypatch.setattr("snnpc.commands.demos.run", run)
    assert main(["demos", "--out", str(tmp_path / "d.npz")]) == 0
    assert main(["--torch-threads", "2", "demos", "--out", str(tmp_path / "d.npz")]) == 0
    assert threads == [1, 2]
