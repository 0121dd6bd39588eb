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
    for path in render_tables.MARKED_FILES:
        for name in re.findall(r"<!-- generated: ([\w-]+) ", (ROOT / path).read_text()):
            assert name in render_tables.BLOCKS, (path, name)


def copy_of_the_docs(folder: Path) -> Path:
    """``folder`` with copies of the generated files and the result files; ``folder``."""
    for path in [*render_tables.MARKED_FILES, *render_tables.WHOLE_FILES]:
        (folder / path).parent.mkdir(parents=True, exist_ok=True)
        (folder / path).write_text((ROOT / path).read_text())
    (folder / "docs" / "results").mkdir(parents=True, exist_ok=True)
    for result in (ROOT / "docs" / "results").glob("*.json"):
        (folder / "docs" / "results" / result.name).write_text(result.read_text())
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
