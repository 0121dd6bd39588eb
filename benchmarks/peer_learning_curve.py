"""Learning curves of the diffusion peer on D3IL's Avoiding task: as shipped, and as D3IL trains.

Both are trained on the same demonstrations (the project's scripted ones, 4 per mode, of a base
seed outside the benchmark's 0-4) for the same number of gradient steps, and flown every
``--every`` steps for ``--rollouts`` test rollouts: success rate, mode entropy and the modes
reached, against gradient steps and wall time (issue #31: a peer at its published strength, and
curves that show whether it converged). Several training seeds per setting, since single
checkpoints swing.

- ``shipped``: the benchmark's Diffusion row as it is (`snnpc.imitation.BenchmarkSettings`'
  peer settings): an MLP 256 x 3, Mish, batch 256, targets scaled by their range, the last
  step's weights, fitted to the demonstrator's mean actions.
- ``d3il``: as D3IL trains its agents (shared/reference.md, section 10): a residual MLP of 6
  layers of 128, Mish, batch 1024, z-scored targets, an exponential moving average of the
  weights (decay 0.995, every step), fitted to the executed actions.

Both: Adam(W without decay) at lr 1e-3, 16 training timesteps sampled by 16 DDIM steps, inputs
z-scored, one torch thread per process.

    python benchmarks/peer_learning_curve.py [--steps 12000] [--every 3000] [--seeds 2]
        [--base-seed 10] [--rollouts 480] [--workers 2]
        [--save docs/results/benchmarks/peer_learning_curve.json] [--plot PNG]
    python benchmarks/peer_learning_curve.py --plot docs/peer_learning_curve.png \
        --from docs/results/benchmarks/peer_learning_curve.json   # the figure, from the file
"""

from __future__ import annotations

import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import torch
from results_file import benchmark_parser, print_tables, save, table

from snn_policy import GenerativePolicy, GenerativeTrainer
from snnpc.imitation.methods import ActorPredictor
from snnpc.imitation.settings import BenchmarkSettings, SeedValues
from snnpc.stages.evaluation import make_actor
from snnpc.tasks.avoiding.demonstrations import collect_demonstrations
from snnpc.tasks.avoiding.metrics import N_MODES, evaluate_policy

_SHIPPED = BenchmarkSettings()
#: Each setting: the network, the trainer and the actions it is fitted to.
SETTINGS: dict[str, dict[str, Any]] = {
    "shipped": {"network": {"hidden_sizes": _SHIPPED.peer_hidden_sizes,
                            "n_steps": _SHIPPED.diffusion_steps},
                "trainer": {"lr": _SHIPPED.peer_lr, "batch_size": _SHIPPED.peer_batch_size},
                "targets": "action_means"},
    "d3il": {"network": {"hidden_sizes": (128,) * 6, "residual": True, "activation": "mish",
                         "n_steps": 16},
             "trainer": {"lr": 1e-3, "batch_size": 1024, "ema_decay": 0.995,
                         "target_scaling": "standard"},
             "targets": "actions"},
}


def curve(job: tuple[str, int, int, int, int, int]) -> dict[str, Any]:
    """One setting and training seed's checkpoints: ``(setting, seed, base seed, steps, every,
    rollouts)`` -> ``{"setting", "seed", "points": [{steps, seconds, success, entropy,
    modes}]}``."""
    name, seed, base_seed, steps, every, rollouts = job
    torch.set_num_threads(1)
    setting = SETTINGS[name]
    seeds = SeedValues.of(base_seed)
    dataset = collect_demonstrations(n_per_mode=4, seed=seeds.demonstrations)
    data = dataset.transitions()
    observation_space, action_space = _spaces()
    torch.manual_seed(seed)
    policy = GenerativePolicy(observation_space, action_space, kind="diffusion",
                              network_kwargs=setting["network"], noise_seed=seed)
    batch = setting["trainer"]["batch_size"]
    per_epoch = math.ceil(len(data["observations"]) / batch)
    points: list[dict[str, Any]] = []
    epochs = math.ceil(steps / per_epoch)
    start, evaluating = time.perf_counter(), 0.0

    def checkpoint(epoch: int, history: Any) -> None:
        """Fly the policy (the averaged weights, where it keeps them) at each checkpoint."""
        nonlocal evaluating
        done = epoch * per_epoch
        if done // every == (done - per_epoch) // every and epoch != epochs:
            return
        tic = time.perf_counter()
        trained = tic - start - evaluating
        predictor = ActorPredictor(make_actor(policy, seeds.evaluation), action_space.low,
                                   action_space.high)
        evaluation = evaluate_policy(predictor, n_rollouts=rollouts, seed=seeds.evaluation,
                                     bootstrap=200)
        evaluating += time.perf_counter() - tic
        points.append({"steps": done, "seconds": trained, "success": evaluation.success_rate,
                       "entropy": evaluation.entropy,
                       "modes": int(np.count_nonzero(evaluation.mode_counts)),
                       "loss": history.loss[-1]})
        print(f"  {name} seed {seed}: {done:6d} steps, success {evaluation.success_rate:.2f}, "
              f"entropy {evaluation.entropy:.2f}", flush=True)

    GenerativeTrainer(seed=seed, **setting["trainer"]).fit(
        policy, data["observations"], data[setting["targets"]], epochs=epochs,
        normalize_inputs=True, progress=False, callback=checkpoint)
    return {"setting": name, "seed": seed, "transitions": len(data["observations"]),
            "points": points}


def _spaces() -> tuple[Any, Any]:
    import gymnasium as gym

    import avoiding_gym  # noqa: F401 (registers Avoiding-v0)
    env = gym.make("Avoiding-v0")
    spaces = env.observation_space, env.action_space
    env.close()
    return spaces


def tables(result: dict[str, Any]) -> dict[str, str]:
    """The docs' table: every checkpoint of every setting and training seed."""
    measured = result["measured"]
    rows = ["| setting | training seed | gradient steps | training seconds | success | "
            "entropy | modes reached |", "|---|---|---|---|---|---|---|"]
    for run in sorted(measured["curves"], key=lambda r: (list(SETTINGS).index(r["setting"]),
                                                         r["seed"])):
        for point in run["points"]:
            rows.append(f"| {run['setting']} | {run['seed']} | {point['steps']:,} | "
                        f"{point['seconds']:.0f} | {point['success']:.2f} | "
                        f"{point['entropy']:.2f} | {point['modes']} of {N_MODES} |")
    note = (f"Avoiding, base seed {measured['base_seed']}'s demonstrations, "
            f"{measured['rollouts']} test rollouts per checkpoint; training seconds exclude "
            "the evaluations.")
    return {"curves": table(rows, note, result)}


def plot(result: dict[str, Any], path: Path) -> None:
    """Success and entropy against gradient steps, one line per setting and seed, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    figure, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharex=True)
    colours = {"shipped": "tab:gray", "d3il": "tab:blue"}
    for run in result["measured"]["curves"]:
        steps = [p["steps"] for p in run["points"]]
        for axis, key in zip(axes, ("success", "entropy"), strict=True):
            axis.plot(steps, [p[key] for p in run["points"]], marker="o",
                      color=colours[run["setting"]], linestyle=("-", "--", ":")[run["seed"] % 3],
                      label=f"{run['setting']}, training seed {run['seed']}")
    for axis, key in zip(axes, ("success rate", "mode entropy"), strict=True):
        measured = result["measured"]
        axis.set_xticks(range(measured["every"], measured["steps"] + 1, measured["every"]))
        axis.xaxis.set_major_formatter(FuncFormatter(lambda value, _: f"{value / 1000:g}k"))
        axis.set_xlabel("gradient steps")
        axis.set_ylabel(key)
        axis.set_ylim(-0.02, 1.02)
        axis.grid(alpha=0.3)
    axes[1].legend(fontsize=8)
    figure.suptitle("Diffusion peer on Avoiding: as shipped and as D3IL trains it")
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=110)
    plt.close(figure)


def main() -> None:
    parser = benchmark_parser(__doc__)
    parser.add_argument("--steps", type=int, default=12000, help="gradient steps per run")
    parser.add_argument("--every", type=int, default=3000, help="steps between checkpoints")
    parser.add_argument("--seeds", type=int, default=2, help="training seeds per setting")
    parser.add_argument("--base-seed", type=int, default=10,
                        help="the demonstrations' and test rollouts' base seed (not 0-4)")
    parser.add_argument("--rollouts", type=int, default=480, help="test rollouts (D3IL: 480)")
    parser.add_argument("--settings", nargs="+", choices=list(SETTINGS), default=list(SETTINGS))
    parser.add_argument("--workers", type=int, default=2, help="processes")
    parser.add_argument("--plot", type=Path, help="write the learning curves as this PNG")
    parser.add_argument("--from", dest="result", type=Path, metavar="RESULT",
                        help="measure nothing: plot and print the result file RESULT")
    args = parser.parse_args()
    if args.result is not None:
        result = json.loads(args.result.read_text())
        if args.plot is not None:
            plot(result, args.plot)
        print_tables(tables(result))
        return
    for name in ("steps", "every", "seeds", "rollouts", "workers"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be at least 1")
    jobs = [(name, seed, args.base_seed, args.steps, args.every, args.rollouts)
            for name in args.settings for seed in range(args.seeds)]
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        curves = list(pool.map(curve, jobs))
    measured = {"base_seed": args.base_seed, "rollouts": args.rollouts, "steps": args.steps,
                "every": args.every, "settings": {k: SETTINGS[k] for k in args.settings},
                "curves": curves}
    result = save(args.save, "peer_learning_curve", sys.argv[1:], measured)
    if args.plot is not None:
        plot(result, args.plot)
    print_tables(tables(result))


if __name__ == "__main__":
    main()
