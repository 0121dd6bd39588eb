"""An imitation task (D3IL's Avoiding, PointMaze): every method on the same demonstrations.

Per benchmark seed (a new draw of the task's scripted demonstrations, and new training and
evaluation seeds), trains MLP, SNN, MDN-tuned, RSNN, Diffusion and Flow (`snnpc.imitation`) and
flies 480 test rollouts of each in the task's env; reports success rate and the entropy over
the task's modes (means over seeds with 95% intervals and the spread), training time and
inference time per method. Writes into ``--out``: one result per
(method, seed) as it finishes (an existing one is skipped, so a stopped run resumes), then
``results.json``, ``results.md`` (the table) and ``paths.png`` (the first seed's paths per
method), all atomically. ``--out`` is a run folder (`snnpc.runfolder`): locked while in use,
every cached file checksummed, and a folder of other settings refused unless ``--force``
(methods and seeds may change).

    python benchmarks/imitation.py --out runs/avoiding                 # 5 seeds, every method
    python benchmarks/imitation.py --task pointmaze --out runs/pointmaze
    python benchmarks/imitation.py --seeds 3 --methods MLP SNN Diffusion --workers 2
    python benchmarks/imitation.py --quick --out /tmp/avoiding-quick   # seconds: a smoke run
    python benchmarks/imitation.py --n-per-mode 16 --epochs 25 --peer-epochs 25 --rsnn-epochs 1
    python benchmarks/imitation.py --select-snn --out runs/avoiding-select  # choose the SNN
    python benchmarks/imitation.py --methods Diffusion Flow --peers d3il --out runs/avoiding-d3il
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

from snnpc.imitation import METHODS, ImitationTask, run_benchmark
from snnpc.imitation.methods import select_snn
from snnpc.imitation.settings import D3IL_PEERS
from snnpc.runfolder import RunFolderError, write_json_atomic
from snnpc.tasks.registry import TASKS

IMITATION_TASKS = {name: t for name, t in TASKS.items() if isinstance(t, ImitationTask)}

# The SNN sizes scored by --select-snn, and the draw they are scored on: not a benchmark seed.
SNN_CANDIDATES = (((64, 64), (5, 0)), ((64, 64), (0, 5)), ((64, 64), (3, 2)),
                  ((64, 64), (2, 0)), ((20, 15), (5, 0)), ((20, 15), (0, 5)))
SELECTION_DRAW = 100


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", default="avoiding", choices=sorted(IMITATION_TASKS),
                        help="the task (default avoiding)")
    parser.add_argument("--seeds", type=int, default=5,
                        help="benchmark seeds 0..N-1 (default 5)")
    parser.add_argument("--first-seed", type=int, default=0, help="first benchmark seed")
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    parser.add_argument("--quick", action="store_true",
                        help="tiny settings (1-2 demonstrations per mode, small networks, "
                             "few epochs, 24-48 rollouts): a smoke run, not a result")
    parser.add_argument("--out", type=Path, default=Path("runs/avoiding"))
    parser.add_argument("--workers", type=int, default=1,
                        help="processes running (method, seed) pairs side by side")
    parser.add_argument("--rollouts", type=int, default=None,
                        help="test rollouts per method and seed (default 480)")
    parser.add_argument("--n-per-mode", type=int, default=None,
                        help="demonstrations per mode (default: the task's, Avoiding's 4 "
                             "for D3IL's 96 in all)")
    parser.add_argument("--epochs", type=int, default=None,
                        help="EM epochs of the MLP, SNN and MDN-tuned (default 100)")
    parser.add_argument("--peer-epochs", type=int, default=None,
                        help="training epochs of Diffusion and Flow (default 100)")
    parser.add_argument("--rsnn-epochs", type=int, default=None,
                        help="SMC-EM epochs of the RSNN (default 5)")
    parser.add_argument("--peers", choices=("shipped", "d3il"), default="shipped",
                        help="train Diffusion and Flow as shipped, or as D3IL trains its agents "
                             "(snnpc.imitation.settings.D3IL_PEERS; --peer-epochs still rules)")
    parser.add_argument("--select-snn", action="store_true",
                        help="instead: score SNN sizes by held-out demonstrations' "
                             "log-likelihood on a draw that is no benchmark seed")
    parser.add_argument("--force", action="store_true",
                        help="empty an --out folder of other settings and start afresh")
    parser.add_argument("--no-progress", action="store_true")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    overrides: dict[str, object] = {"methods": tuple(args.methods),
                                    **(D3IL_PEERS if args.peers == "d3il" else {})}
    for name, key in (("rollouts", "test_rollouts"), ("n_per_mode", "n_per_mode"),
                      ("epochs", "epochs"), ("peer_epochs", "peer_epochs"),
                      ("rsnn_epochs", "rsnn_epochs")):
        if getattr(args, name) is not None:
            overrides[key] = getattr(args, name)
    task = IMITATION_TASKS[args.task]
    settings = task.settings(0, args.quick, overrides)
    torch.set_num_threads(1)
    if args.select_snn:
        dataset = task.collect_demonstrations(settings.n_per_mode, SELECTION_DRAW)
        scores = select_snn(task.spaces(), dataset, settings, SNN_CANDIDATES, seed=0,
                            progress=not args.no_progress)
        print("| hidden | Bernoulli units | configurations | held-out nats per step (last "
              "epoch) | best (epoch) | precision scale |")
        print("|---|---|---|---|---|---|")
        for s in scores:
            print(f"| {tuple(s['hidden_sizes'])} | {tuple(s['stochastic_sizes'])} | "
                  f"{s['configurations']} | {s['validation_log_likelihood']:.2f} | "
                  f"{s['best']:.2f} ({s['best_epoch']}) | {s['precision_scale']:.2f} |")
        write_json_atomic(args.out / "snn_selection.json",
                          {"task": task.name, "draw": SELECTION_DRAW,
                           "settings": settings.to_dict(),
                           "scores": scores})
        return {"scores": scores}
    start = time.perf_counter()
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    report = run_benchmark(task, settings, seeds, args.out, workers=args.workers,
                           progress=not args.no_progress, force=args.force)
    print((args.out / "results.md").read_text())
    print(f"wall time {time.perf_counter() - start:.0f} s; written: {args.out / 'results.json'}, "
          f"{args.out / 'results.md'}, {args.out / 'paths.png'}")
    return report


if __name__ == "__main__":
    try:
        main()
    except RunFolderError as error:  # not a bug: one line, as the snnpc command line does
        print(f"imitation.py: {error}", file=sys.stderr)
        sys.exit(2)
