"""Fixtures of the snnpc tests: a run folder locked by a real second process."""

import subprocess
import sys

import pytest

# Opens the run folder argv[1], says so, and holds it until its stdin is closed.
HOLDER = """
import pathlib, sys
from snnpc.runfolder import open_run_folder
with open_run_folder(pathlib.Path(sys.argv[1]), {"holder": True}) as run:
    (run / "marker.txt").write_text("the holder's work")
    print("locked", flush=True)
    sys.stdin.read()
"""


@pytest.fixture
def held_run(tmp_path):
    """A run folder held by a live second process: yields ``(folder, process)``.

    The process has written ``marker.txt`` into the folder; it exits (and releases the lock)
    when the test ends.
    """
    folder = tmp_path / "held"
    process = subprocess.Popen([sys.executable, "-c", HOLDER, str(folder)],
                               stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert process.stdout is not None and process.stdout.readline() == "locked\n"
        yield folder, process
    finally:
        if process.returncode is None:  # not yet ended by the test
            process.communicate(timeout=60)  # closes its stdin: it releases the lock, exits
