"""A benchmark's ``--save`` writes the result file its ``tables`` renders the docs from."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("render_tables", ROOT / "tools" / "render_tables.py")
render_tables = importlib.util.module_from_spec(spec)
spec.loader.exec_module(render_tables)


def test_a_saved_run_renders_the_tables_it_printed(tmp_path):
    path = tmp_path / "results" / "em_epoch.json"
    run = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "em_epoch.py"), "--points",
                          "50", "--repeats", "1", "--save", str(path)],
                         capture_output=True, text=True, check=True, timeout=300)
    result = json.loads(path.read_text())
    assert result["benchmark"] == "em_epoch"
    # The command to measure again, without where this run was saved.
    assert result["command"] == "python benchmarks/em_epoch.py --points 50 --repeats 1"
    assert {"cpu", "cores", "load_average", "versions", "date"} <= set(result["machine"])
    tables = render_tables.benchmark_tables("em_epoch")(result)
    assert tables and all(table in run.stdout for table in tables.values())


def test_every_committed_result_file_renders():
    # Each committed result renders with its script's current tables(), so a script that
    # changes what it saves cannot leave its docs' result file behind unnoticed.
    files = sorted((ROOT / "docs" / "results" / "benchmarks").glob("*.json"))
    assert files
    for path in files:
        result = json.loads(path.read_text())
        assert result["benchmark"] == path.stem
        tables = render_tables.benchmark_tables(path.stem)(result)
        assert tables and all(table.strip() for table in tables.values()), path.name
