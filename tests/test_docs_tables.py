"""The README's and docs' results tables are what tools/render_tables.py makes of the
committed result files (docs/results/*.json): none is typed, none drifts."""

import importlib.util
import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("render_tables", ROOT / "tools" / "render_tables.py")
render_tables = importlib.util.module_from_spec(spec)
spec.loader.exec_module(render_tables)


def test_every_committed_table_is_what_its_result_files_give():
    stale = [str(path.relative_to(ROOT)) for path, text in render_tables.render_all().items()
             if path.read_text() != text]
    assert not stale, f"run python tools/render_tables.py: {stale} differ from their results"


def test_every_marked_table_has_a_generator_and_the_readme_has_its_tables():
    readme = (ROOT / "README.md").read_text()
    names = re.findall(r"<!-- generated: ([\w-]+) ", readme)
    assert {"readme-table1", "readme-table1-sizes"} <= set(names)
    for path in render_tables.marked_files():
        for name in re.findall(r"<!-- generated: ([\w-]+) ", (ROOT / path).read_text()):
            assert (name in render_tables.BLOCKS
                    or render_tables.BENCHMARK_BLOCK.fullmatch(name)), (path, name)


def copy_of_the_docs(folder: Path) -> Path:
    """``folder`` with copies of the generated files and the result files; ``folder``."""
    results = (ROOT / "docs" / "results").rglob("*.json")
    for path in [*render_tables.marked_files(), *render_tables.WHOLE_FILES, *results]:
        path = ROOT / path
        (folder / path.relative_to(ROOT)).parent.mkdir(parents=True, exist_ok=True)
        (folder / path.relative_to(ROOT)).write_text(path.read_text())
    return folder


def test_a_changed_result_changes_the_table(tmp_path):
    # The check can fail: a copy of the tree's generated files and results, one result edited.
    copy_of_the_docs(tmp_path)
    assert all(path.read_text() == text
               for path, text in render_tables.render_all(tmp_path).items())
    edited = tmp_path / "docs" / "results" / "paper_seed1.json"
    data = json.loads(edited.read_text())
    data["methods"]["MLP"]["per_seed"][0]["crash_rate"] = 0.999
    edited.write_text(json.dumps(data))
    changed = render_tables.render_all(tmp_path)
    assert changed[tmp_path / "README.md"] != (tmp_path / "README.md").read_text()


def test_a_marker_without_a_generator_is_an_error(tmp_path):
    copy_of_the_docs(tmp_path)
    readme = tmp_path / "README.md"
    readme.write_text(readme.read_text() + "\n" + render_tables.BEGIN.format(name="typo")
                      + "\nx\n" + render_tables.END + "\n")
    with pytest.raises(KeyError, match="typo"):
        render_tables.render_all(tmp_path)


def test_no_results_table_in_the_docs_is_typed_by_hand():
    typed = {path: render_tables.typed_tables((ROOT / path).read_text())
             for path in render_tables.marked_files()}
    assert not {path: found for path, found in typed.items() if found}


def test_a_typed_results_table_is_found_and_a_generated_or_bounds_only_one_is_not():
    typed = "| method | crash |\n|---|---|\n| MLP | 30.7% |\n"
    bounds = "| what | budget |\n|---|---|\n| env | <= 1.5x, reset < 2 ms |\n"
    timed = "| stage | time |\n|---|---|\n| laser | 54 us |\n"
    generated = (render_tables.BEGIN.format(name="readme-table1") + "\n\n" + typed + "\n"
                 + render_tables.END + "\n")
    assert render_tables.typed_tables(typed) == ["| method | crash |"]
    assert render_tables.typed_tables(timed) == ["| stage | time |"]
    assert render_tables.typed_tables(bounds) == []
    assert render_tables.typed_tables(generated) == []


def test_a_benchmark_block_renders_its_scripts_table_from_its_result_file(tmp_path):
    # The twin's speed table: edit the committed result and the rendered ratio follows.
    copy_of_the_docs(tmp_path)
    edited = tmp_path / "docs" / "results" / "benchmarks" / "analytic_twin.json"
    data = json.loads(edited.read_text())
    data["measured"]["speed"]["rotor"]["twin"]["cpu"] = 123456.0
    data["measured"]["speed"]["rotor"]["pybullet"]["cpu"] = 1000.0
    edited.write_text(json.dumps(data))
    text = render_tables.render_all(tmp_path)[tmp_path / "docs" / "benchmarks.md"]
    assert "| rotor | 123,456 | 1,000 | 123x |" in text


def test_a_benchmark_block_naming_no_table_of_its_script_is_an_error(tmp_path):
    copy_of_the_docs(tmp_path)
    docs = tmp_path / "docs" / "benchmarks.md"
    docs.write_text(docs.read_text() + "\n" + render_tables.BEGIN.format(
        name="bench-analytic_twin-typo") + "\n" + render_tables.END + "\n")
    with pytest.raises(KeyError, match="renders no table 'typo'"):
        render_tables.render_all(tmp_path)
