"""Write the results tables of the README and docs/ from the committed result files.

No results table in the README or docs/ is typed: each lies between the markers

    <!-- generated: NAME (python tools/render_tables.py) -->

    ...

    <!-- end generated -->

or fills a whole file (`WHOLE_FILES`), and is rendered here from docs/results/*.json, the
summaries of the runs that give it (`collect` writes them from run folders). A block named
``bench-<script>-<table>`` is a benchmark's: ``benchmarks/<script>.py``'s own ``tables``
function renders it from the result file that script wrote with ``--save``,
``docs/results/benchmarks/<script>.json`` (see benchmarks/results_file.py). Every markdown file
of the README and docs/ (not docs/history/, the record of earlier sessions) may hold blocks. Run

    python tools/render_tables.py              # rewrite every generated table
    python tools/render_tables.py --check      # exit 1 if a committed table differs
    python tools/render_tables.py --collect RUN NAME   # RUN/results.json -> docs/results/NAME.json

tests/test_docs_tables.py runs the check, so a table and its result files cannot drift apart.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"
BEGIN = "<!-- generated: {name} (python tools/render_tables.py) -->"
END = "<!-- end generated -->"
BLOCK_START = re.compile(r"<!-- generated: [\w-]+ ")
BLOCK = re.compile(r"<!-- generated: (?P<name>[\w-]+) \(python tools/render_tables\.py\) -->\n"
                   r"(?P<body>.*?)" + re.escape(END), re.DOTALL)
BASE_SEEDS = (0, 1, 2, 3, 4)
# The rows of the paper's experiment: (row, result-file prefix, method in it).
PAPER_ROWS = (("MLP", "paper", "MLP"), ("SNN (5 epochs)", "paper", "SNN(5)"),
              ("SNN (10 epochs)", "paper", "SNN(10)"), ("SNN (15 epochs)", "paper", "SNN(15)"),
              ("SNN (15 epochs), `--snn-draws episode`", "paper_episode", "SNN(15)"),
              ("MDN (mixture density)", "paper", "MDN"), ("recurrent SNN", "paper", "RSNN"))
# Base seed 0's run of the paper's experiment (the README's second command) again, under
# changes that should not matter, by result file; the last three are what other machines gave.
PERTURBATIONS = (("as run (docs/results/paper_seed0.json)", "paper_seed0"),
                 ("run again", "paper_seed0_again"),
                 ("torch on 2 threads in every process", "paper_seed0_threads2"),
                 ("numpy's BLAS on its Sandy Bridge kernels (no FMA)", "paper_seed0_blas"),
                 ("another machine: the history log's (2026-12-15)", "paper_seed0_machine_log"),
                 ("another machine: a fresh clone's (issue #28)", "paper_seed0_machine_issue28"),
                 ("another machine: this session's (2026-12-24, `--workers 1`)",
                  "paper_seed0_machine_2026_12_24"))
TABLE1_METHODS = ("MLP", "SNN(5)", "SNN(10)", "SNN(15)", "MDN", "RSNN")


def per_training_seed(result: dict[str, Any], method: str, metric: str) -> list[float]:
    """``metric`` of ``method`` for each training seed of one result file ([] if absent)."""
    row = result["methods"].get(method)
    return [] if row is None else [float(s[metric]) for s in row["per_seed"]]


def crashes_per_training_seed(result: dict[str, Any], method: str) -> str:
    """Crash % per training seed, ``a / b / c`` (``-`` where the file has none)."""
    values = per_training_seed(result, method, "crash_rate")
    return " / ".join(percent(v) for v in values) if values else "-"


def percent(value: float) -> str:
    return f"{100 * value:.1f}"


def paper_table(results: Callable[[str], dict[str, Any]]) -> str:
    """The README's headline table: the paper's experiment over base seeds 0-4."""
    paper = results("paper_seed0")["paper_table1"]
    lines = ["| method | paper's Table 1 | mean | min-max | base seed 0, per training seed "
             "| side entropy |", "|---|---|---|---|---|---|"]
    for row, prefix, method in PAPER_ROWS:
        runs = [results(f"{prefix}_seed{s}") for s in BASE_SEEDS]
        crashes = [c for run in runs for c in per_training_seed(run, method, "crash_rate")]
        entropies = [e for run in runs for e in per_training_seed(run, method, "side_entropy")
                     if math.isfinite(e)]
        first = crashes_per_training_seed(runs[0], method)
        reference = paper.get(method, {}).get("crash", "-") if prefix == "paper" else "-"
        entropy = f"{sum(entropies) / len(entropies):.2f}" if entropies else "-"
        lines.append(f"| {row} | {reference} | {percent(sum(crashes) / len(crashes))} "
                     f"| {percent(min(crashes))}-{percent(max(crashes))} | {first} | {entropy} |")
    return "\n".join(lines) + "\n"


def paper_sizes(results: Callable[[str], dict[str, Any]]) -> str:
    """One line on the runs behind `paper_table`."""
    first = results("paper_seed0")
    seeds = first["settings"]["n_seeds"]
    rollouts = first["settings"]["test_rollouts"]
    versions = first.get("versions", {})
    return (f"Base seeds {BASE_SEEDS[0]}-{BASE_SEEDS[-1]}, {seeds} training seeds each, "
            f"{rollouts} test rollouts per training seed: {len(BASE_SEEDS) * seeds} trained "
            f"models per row. Measured with torch {versions.get('torch', '?')}, numpy "
            f"{versions.get('numpy', '?')}, PyBullet {versions.get('pybullet', '?')} on "
            f"{first.get('machine', 'an x86-64 CPU')}.\n")


def perturbation_table(results: Callable[[str], dict[str, Any]]) -> str:
    """Crash % of base seed 0's run per training seed, under changes that should not matter.

    A cell equal to the first row's is marked "(same)".
    """
    base = results("paper_seed0")
    lines = ["| base seed 0, crash % per training seed | " + " | ".join(TABLE1_METHODS) + " |",
             "|---|" + "---|" * len(TABLE1_METHODS)]
    for label, name in PERTURBATIONS:
        run = results(name)
        cells = []
        for method in TABLE1_METHODS:
            text = crashes_per_training_seed(run, method)
            same = (name != "paper_seed0" and text != "-"
                    and text == crashes_per_training_seed(base, method))
            cells.append(f"{text} (same)" if same else text)
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def per_base_seed_table(prefix: str) -> Callable[[Callable[[str], dict[str, Any]]], str]:
    """Crash % per base seed (mean over its training seeds) of the runs ``PREFIX_seedS``."""
    def render(results: Callable[[str], dict[str, Any]]) -> str:
        runs = {s: results(f"{prefix}_seed{s}") for s in BASE_SEEDS}
        methods = [m for m in TABLE1_METHODS if m in runs[BASE_SEEDS[0]]["methods"]]
        lines = ["| method | " + " | ".join(f"base seed {s}" for s in BASE_SEEDS)
                 + " | side entropy, mean |", "|---|" + "---|" * (len(BASE_SEEDS) + 1)]
        for method in methods:
            cells = []
            for s in BASE_SEEDS:
                crashes = per_training_seed(runs[s], method, "crash_rate")
                cells.append(f"{percent(sum(crashes) / len(crashes))} "
                             f"({percent(min(crashes))}-{percent(max(crashes))})")
            entropies = [e for s in BASE_SEEDS
                         for e in per_training_seed(runs[s], method, "side_entropy")
                         if math.isfinite(e)]
            entropy = f"{sum(entropies) / len(entropies):.2f}" if entropies else "-"
            lines.append(f"| {method} | " + " | ".join(cells) + f" | {entropy} |")
        return "\n".join(lines) + "\n"
    return render


def training_seed_table(name: str) -> Callable[[Callable[[str], dict[str, Any]]], str]:
    """Crash % and side entropy per training seed of the run of result file ``name``."""
    def render(results: Callable[[str], dict[str, Any]]) -> str:
        run = results(name)
        lines = ["| method | crash %, per training seed | side entropy, per training seed |",
                 "|---|---|---|"]
        for method in TABLE1_METHODS:
            entropies = per_training_seed(run, method, "side_entropy")
            lines.append(f"| {method} | {crashes_per_training_seed(run, method)} | "
                         + " / ".join("-" if not math.isfinite(e) else f"{e:.2f}"
                                      for e in entropies) + " |")
        return "\n".join(lines) + "\n"
    return render


def table1(name: str) -> Callable[[Callable[[str], dict[str, Any]]], str]:
    """A whole table1.md: what the run of result file ``name`` wrote (`table1_markdown`)."""
    def render(results: Callable[[str], dict[str, Any]]) -> str:
        from snnpc.report import table1_markdown

        result = results(name)
        methods = result["methods"]  # the file's keys are sorted: Table 1's order again
        order = [m for m in TABLE1_METHODS if m in methods]
        order += sorted(set(methods) - set(order))
        return table1_markdown({m: methods[m] for m in order}, result["settings"])
    return render


def imitation_table(name: str, task_name: str) -> Callable[[Callable[[str], dict[str, Any]]], str]:
    """An imitation benchmark's table (`snnpc.imitation.report.markdown_table`) of result ``name``.

    The same table as the run's own results.md, from the committed summary.
    """
    def render(results: Callable[[str], dict[str, Any]]) -> str:
        from snnpc.imitation import BenchmarkSettings
        from snnpc.imitation.report import markdown_table
        from snnpc.tasks.registry import TASKS

        result = results(name)
        settings = BenchmarkSettings(**result["settings"])
        methods = result["methods"]  # the file's keys are sorted: the settings' order again
        table = {m: methods[m] for m in settings.methods if m in methods}
        return markdown_table(TASKS[task_name], table, settings)
    return render


def run_stages_table(results: Callable[[str], dict[str, Any]]) -> str:
    """Seconds per stage of the README's two runs (their result files' ``timings_s``).

    Stages run as tasks on the run's workers, side by side, so they add up to more than the
    run's wall time.
    """
    runs = (("default observation", "default_seed0"), ("paper's experiment", "paper_seed0"))
    timings = [results(name)["timings_s"] for _, name in runs]
    seeds = results("paper_seed0")["settings"]["n_seeds"]
    lines = ["| stage, s | " + " | ".join(label for label, _ in runs) + " |",
             "|---|" + "---|" * len(runs),
             "| demonstrations | " + " | ".join(f"{t['demonstrations']:.0f}" for t in timings)
             + " |"]
    for stage in ("training", "evaluation"):
        cells = [" / ".join(f"{t[f'{stage}_seed{i}']:.0f}" for i in range(seeds)) for t in timings]
        lines.append(f"| {stage}, per training seed | " + " | ".join(cells) + " |")
    first = results("paper_seed0")
    return ("\n".join(lines) + f"\n\nEach stage's own seconds (training seeds 0 / 1 / 2), as "
            f"the runs' result files record them, on {first.get('machine', 'an x86-64 CPU')} "
            "with `--workers 2`: the stages run side by side on the workers, so they add up to "
            "more than a run's wall time.\n")


BLOCKS: dict[str, Callable[[Callable[[str], dict[str, Any]]], str]] = {
    "readme-table1": paper_table, "readme-table1-sizes": paper_sizes,
    "readme-run-stages": run_stages_table,
    "perturbations": perturbation_table,
    "paper-per-base-seed": per_base_seed_table("paper"),
    "paper-episode-per-base-seed": per_base_seed_table("paper_episode"),
    "default-per-training-seed": training_seed_table("default_seed0"),
    "wide-per-training-seed": training_seed_table("paper_wide_seed0"),
    "pointmaze-benchmark": imitation_table("pointmaze", "pointmaze"),
    "avoiding-d3il-peers": imitation_table("avoiding_d3il_peers", "avoiding"),
}
WHOLE_FILES: dict[str, Callable[[Callable[[str], dict[str, Any]]], str]] = {
    "docs/table1_laser_velocity.md": table1("paper_seed0"),
    "docs/table1.md": table1("default_seed0"),
    "docs/table1_laser_velocity_wide.md": table1("paper_wide_seed0"),
}
BENCHMARK_BLOCK = re.compile(r"bench-(?P<script>[a-z_]+)-(?P<table>[\w-]+)")


def marked_files(root: Path = ROOT) -> list[str]:
    """The files that may hold generated blocks: the README and docs/*.md, by relative path."""
    docs = sorted(str(p.relative_to(root)) for p in (root / "docs").glob("*.md"))
    return ["README.md", *(path for path in docs if path not in WHOLE_FILES)]


def benchmark_tables(script: str) -> Callable[[dict[str, Any]], dict[str, str]]:
    """The ``tables`` function of ``benchmarks/<script>.py`` (this checkout's)."""
    spec = importlib.util.spec_from_file_location(f"benchmark_{script}",
                                                  ROOT / "benchmarks" / f"{script}.py")
    if spec is None or spec.loader is None:
        raise KeyError(f"no benchmark script benchmarks/{script}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # a dataclass's annotations are resolved through it
    environment = dict(os.environ)  # a script pins the BLAS's threads when it is imported
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
        os.environ.clear()
        os.environ.update(environment)
    tables: Callable[[dict[str, Any]], dict[str, str]] = module.tables
    return tables


def render_all(root: Path = ROOT) -> dict[Path, str]:
    """Every generated file's text as it should be, by path (unchanged text for none)."""
    cache: dict[str, dict[str, Any]] = {}
    benchmarks: dict[str, dict[str, str]] = {}

    def results(name: str) -> dict[str, Any]:
        if name not in cache:
            cache[name] = json.loads((root / "docs" / "results" / f"{name}.json").read_text())
        return cache[name]

    def benchmark_table(path: str, script: str, table: str) -> str:
        if script not in benchmarks:
            result = results(f"benchmarks/{script}")
            benchmarks[script] = benchmark_tables(script)(result)
        if table not in benchmarks[script]:
            raise KeyError(f"{path}: benchmarks/{script}.py renders no table {table!r} "
                           f"(it renders {sorted(benchmarks[script])})")
        return benchmarks[script][table].rstrip("\n") + "\n"

    texts = {root / path: render(results) for path, render in WHOLE_FILES.items()}
    for path in marked_files(root):
        text = (root / path).read_text()

        def fill(match: re.Match[str], path: str = path) -> str:
            name = match["name"]
            bench = BENCHMARK_BLOCK.fullmatch(name)
            if bench:
                body = benchmark_table(path, bench["script"], bench["table"])
                return BEGIN.format(name=name) + "\n\n" + body + "\n" + END
            if name not in BLOCKS:
                raise KeyError(f"{path}: no generator for the table {name!r}")
            # Blank lines around the table: markdown renders it apart from the markers.
            return BEGIN.format(name=name) + "\n\n" + BLOCKS[name](results) + "\n" + END

        texts[root / path] = BLOCK.sub(fill, text)
    return texts


# A measured figure in a table row: a decimal, a percentage, a thousands-grouped count, a
# ratio ("1.3x") or a time ("89 us"). A bound stated as such ("<= 1.5x", "at least 0.8x") is a
# target, not a figure.
MEASURED = re.compile(r"\d+\.\d+|\d+\s?%|\d{1,3}(,\d{3})+|\d+x\b|\d+\s?(us|ms|s|min)\b")
BOUND = re.compile(r"(<=|>=|<|>|at most|at least|target|budget)\s*\d+(\.\d+)?(\s?%|x|\s?s\b|"
                   r"\s?ms\b)?")
# Tables of inputs and rules, not of results: their numbers are arguments or specifications.
NOT_RESULTS = {
    "| fault | what happens |": "faults and the messages they give",
    "| fault | what it gives |": "faults and the messages they give",
    "| | PyBullet (`QuadrotorObstacleEnv`, `PyBulletVectorEnv`) | analytic twin |":
        "the two backends' rules side by side",
}


def typed_tables(text: str) -> list[str]:
    """The header rows of tables in ``text``, outside generated blocks, whose rows hold a
    measured figure typed by hand (``MEASURED``), unless the table is one of ``NOT_RESULTS``."""
    found, header, inside = [], None, False
    for line in text.splitlines():
        if BLOCK_START.match(line):
            inside = True
        elif line.startswith(END):
            inside = False
        elif not inside and line.startswith("|"):
            if header is None:
                header = line
            elif (header not in NOT_RESULTS and not line.startswith("|---")
                  and MEASURED.search(BOUND.sub("", line)) and header not in found):
                found.append(header)
        else:
            header = None
    return found


def collect(run: Path, name: str, machine: str | None = None) -> Path:
    """Write the summary of run folder ``run`` as the result file ``docs/results/NAME.json``.

    The run's results.json without its training histories (kept in the run folder), with
    every test rollout's summary per method and training seed (an imitation benchmark's: its
    aggregates and every (method, seed)'s summary and timings).
    """
    results = json.loads((run / "results.json").read_text())
    results.pop("training", None)
    for result in results.get("results", []):  # an imitation benchmark's (method, seed)s
        result.pop("training", None)
    if machine:
        results["machine"] = machine
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    path.write_text(json.dumps(results, indent=1, sort_keys=True) + "\n")
    return path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if a table differs")
    parser.add_argument("--collect", nargs=2, metavar=("RUN", "NAME"),
                        help="summarize run folder RUN as docs/results/NAME.json")
    parser.add_argument("--machine", help="the CPU the collected run ran on")
    args = parser.parse_args()
    if args.collect:
        print(f"wrote {collect(Path(args.collect[0]), args.collect[1], args.machine)}")
        return 0
    typed = [f"{path}: {header}" for path in marked_files()
             for header in typed_tables((ROOT / path).read_text())]
    if typed:
        print("results tables typed by hand (generate them from a result file):\n  "
              + "\n  ".join(typed), file=sys.stderr)
        return 1
    stale = []
    for path, text in render_all().items():
        if path.read_text() != text:
            stale.append(path.relative_to(ROOT))
            if not args.check:
                path.write_text(text)
    if args.check and stale:
        print("stale generated tables (run python tools/render_tables.py): "
              + ", ".join(map(str, stale)), file=sys.stderr)
        return 1
    print(("rewrote " + ", ".join(map(str, stale))) if stale else "every table is current")
    return 0


if __name__ == "__main__":
    sys.exit(main())
