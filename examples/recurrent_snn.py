"""Memory task: a recurrent SNN keeps the mode it draws at t = 0; a feed-forward SNN switches.

Demonstrations drift a 1-D point from p = 0 at speed +1 or -1 (noise std 0.1) for 20 steps of
0.1 s, the side drawn at t = 0 and kept. The observation is |p|: it is the same for both sides,
so at every step the demonstrated action is a 50/50 mixture of +1 and -1 given what the policy
sees. Two policies with the same layers (hidden 16, 16 tanh units, one Bernoulli unit in the
second layer, M = 30) are trained on the same 64 trajectories:

- ``SNNPolicy`` by generalized EM on the steps as independent points (``EMTrainer``);
- ``RecurrentSNNPolicy`` by SMC-EM on the sequences (``SMCEMTrainer``, SIR, windows of 5).

Both then fly the task closed loop through ``predict`` (the RSNN carrying its state). Prints
the held-out log-likelihood per step and the number of mode switches (sign changes of the
action) per episode, and saves ``recurrent_snn.png`` (paths of 20 episodes per policy and the
switch-count histograms) and ``recurrent_snn.json`` in ``--out``.

    python examples/recurrent_snn.py            # about a minute on one core
    python examples/recurrent_snn.py --quick    # a smoke run in ~15 s
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from matplotlib.figure import Figure

from snn_policy import EMTrainer, RecurrentSNNPolicy, SMCEMTrainer, SNNPolicy
from snn_policy.io import write_atomic

STEPS, DT, NOISE = 20, 0.1, 0.1
OBS_SPACE = gym.spaces.Box(0.0, np.inf, (1,), np.float32)
ACTION_SPACE = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)
SIZES = dict(hidden_sizes=(16, 16), stochastic_sizes=(0, 1), activation="tanh",
             output_std="learned", log_std_init=-1.0)


def demonstrations(n: int, rng: np.random.Generator) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """n trajectories: observations ``(T, 1)`` = |p_t| and actions ``(T, 1)`` = side + noise."""
    obs, actions = [], []
    for _ in range(n):
        u = rng.choice([-1.0, 1.0]) + NOISE * rng.normal(size=(STEPS, 1))
        p = np.concatenate([[0.0], np.cumsum(DT * u[:-1, 0])])
        obs.append(np.abs(p)[:, None].astype(np.float32))
        actions.append(u.astype(np.float32))
    return obs, actions


def fly(policy, episodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Closed-loop episodes through ``predict`` (all at once, one row per episode).

    :return: positions ``(episodes, T + 1)`` and switch counts ``(episodes,)``.
    """
    positions = np.zeros((episodes, STEPS + 1))
    signs = np.zeros((episodes, STEPS))
    state, starts = None, np.ones(episodes, dtype=bool)
    for t in range(STEPS):
        obs = np.abs(positions[:, t : t + 1]).astype(np.float32)
        actions, state = policy.predict(obs, state, starts, deterministic=False)
        starts = np.zeros(episodes, dtype=bool)
        signs[:, t] = np.sign(actions[:, 0])
        positions[:, t + 1] = positions[:, t] + DT * actions[:, 0]
    return positions, (signs[:, 1:] != signs[:, :-1]).sum(axis=1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--epochs", type=int, default=40)
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("runs/recurrent_snn"))
    parser.add_argument("--quick", action="store_true", help="10 epochs, 200 episodes")
    args = parser.parse_args()
    if args.quick:
        args.epochs, args.episodes = 10, 200
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    obs, actions = demonstrations(64, rng)
    test_obs, test_actions = demonstrations(256, rng)

    torch.manual_seed(args.seed)
    snn = SNNPolicy(OBS_SPACE, ACTION_SPACE, lambda _: 1e-3, **SIZES)
    em = EMTrainer(n_samples=30, lr=2e-2, batch_size=50, seed=args.seed, validation_samples=None)
    em.fit(snn, np.concatenate(obs), np.concatenate(actions), epochs=args.epochs,
           normalize_inputs=True)
    torch.manual_seed(args.seed)
    rsnn = RecurrentSNNPolicy(OBS_SPACE, ACTION_SPACE, **SIZES)
    smc = SMCEMTrainer(n_samples=30, lr=2e-2, batch_size=16, unroll=5, seed=args.seed,
                       validation_samples=1000)
    smc.fit(rsnn, obs, actions, epochs=args.epochs, normalize_inputs=True)

    torch.manual_seed(args.seed)
    rsnn.seed(args.seed)
    results = {}
    for name, policy, trainer, test in (
        ("SNN (feed-forward)", snn, em, (np.concatenate(test_obs), np.concatenate(test_actions))),
        ("RSNN (recurrent, SMC-EM)", rsnn, smc, (test_obs, test_actions)),
    ):
        positions, switches = fly(policy, args.episodes)
        results[name] = dict(
            held_out_log_likelihood_per_step=trainer.evaluate(policy, *test),
            mean_switches=float(switches.mean()),
            share_without_switch=float((switches == 0).mean()),
            share_right=float((positions[:, -1] > 0).mean()),
            positions=positions,
            switches=switches,
        )
    print(f"{args.epochs} epochs, {args.episodes} closed-loop episodes of {STEPS} steps")
    print("log-likelihood bounds per step: 0.85 with memory, 0.19 without (noise std 0.1)")
    print(f"{'policy':<28} {'held-out LL':>11} {'switches':>9} {'no switch':>10} {'right':>6}")
    for name, r in results.items():
        print(f"{name:<28} {r['held_out_log_likelihood_per_step']:11.3f} "
              f"{r['mean_switches']:9.2f} {r['share_without_switch']:10.2f} "
              f"{r['share_right']:6.2f}")

    figure = Figure(figsize=(11, 4.2), constrained_layout=True)
    axes = figure.subplots(1, 3)
    time = DT * np.arange(STEPS + 1)
    for ax, (name, r) in zip(axes[:2], results.items(), strict=True):
        for path in r["positions"][:20]:
            ax.plot(time, path, lw=1.0)
        ax.set_title(f"{name}\nmean {r['mean_switches']:.2f} switches per episode")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("position p")
    bins = np.arange(STEPS + 1) - 0.5
    for name, r in results.items():
        axes[2].hist(r["switches"], bins=bins, alpha=0.6, label=name)
    axes[2].set_xlabel("mode switches per episode")
    axes[2].set_ylabel("episodes")
    axes[2].legend()
    write_atomic(args.out / "recurrent_snn.png", lambda p: figure.savefig(p, dpi=120,
                                                                             format="png"))
    summary = {
        name: {k: v for k, v in r.items() if k not in ("positions", "switches")}
        for name, r in results.items()
    }
    summary["settings"] = vars(args) | {"out": str(args.out)}

    def write_json(p: str) -> None:
        with open(p, "w") as f:
            json.dump(summary, f, indent=2)

    write_atomic(args.out / "recurrent_snn.json", write_json)
    print(f"saved {args.out / 'recurrent_snn.png'} and {args.out / 'recurrent_snn.json'}")


if __name__ == "__main__":
    main()
