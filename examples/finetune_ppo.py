"""Fine-tune an EM-trained SNNPolicy with Stable-Baselines3's PPO in the PyBullet env.

The supervised phase (examples/train_snn_policy.py) gives a policy that already flies; PPO
then optimizes it on the env's reward, in the env it was trained for (its id and settings,
recorded next to the policy). The policy's mixture log-probability is exact (all 2^2
configurations enumerated), so PPO's probability ratio is exactly 1 before each update.

What to expect (measured in docs/history/results-log.md on a policy that train_snn_policy.py trained
with the pipeline's settings of then, a constant rate and no fan-out std): the env's reward
has no term for the side taken,
so PPO is free to shift the modes' shares. With the defaults (20,000 steps) the return stays
where it was and the crash rate at 0%, while the left/right split drifts (44/56 to 32/68; 20/80
after 100,000 steps). Fine-tuning here does not improve the policy; it is a recipe for tasks
whose reward says what the demonstrations could not.

With ``--draws episode`` PPO's rollouts hold one draw of the Bernoulli units per episode (SB3's
gSDE hooks: ``use_sde=True``, and ``snn_policy.HeldDrawsPerEpisode``), as the policy is flown
with ``evaluate_policy.py --draws episode``.

    python examples/finetune_ppo.py --policy runs/policies/snn_policy.pt --steps 20000
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

import quadrotor_gym  # noqa: F401 (registers QuadrotorObstacle-v0)
from snn_policy import HeldDrawsPerEpisode, SNNPolicy
from snnpc.policy_files import PolicyEnvError, load_policy, save_policy
from snnpc.threads import set_torch_threads


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", type=Path, default=Path("runs/policies/snn_policy.pt"))
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--out", type=Path, default=Path("runs/policies/ppo_finetuned"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--draws", choices=["step", "episode"], default="step",
                        help="PPO's rollouts draw the SNN's configuration at every step, or "
                             "hold one draw per episode (use_sde=True with HeldDrawsPerEpisode)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace a fine-tuned model already saved at --out")
    args = parser.parse_args()
    set_torch_threads()  # one thread: the fastest for networks this small
    policy_path = args.out.with_name(args.out.name + "_policy.pt")
    existing = [str(p) for p in (args.out.with_name(args.out.name + ".zip"), policy_path)
                if p.exists()]
    if existing and not args.overwrite:
        parser.error(f"{', '.join(existing)} exists; pass --overwrite to replace it")

    try:
        trained, env_id, env_kwargs = load_policy(args.policy)
    except (FileNotFoundError, PolicyEnvError) as error:
        parser.error(str(error))
    if not isinstance(trained, SNNPolicy):
        parser.error(f"{args.policy} is a {type(trained).__name__}; this example fine-tunes an "
                     "SNNPolicy (PPO starts from its weights)")
    kwargs = trained._get_constructor_parameters()
    policy_kwargs = {k: kwargs[k] for k in ("hidden_sizes", "stochastic_sizes", "activation",
                                            "output_std", "output_covariance", "log_std_init",
                                            "net_arch")}
    env = make_vec_env(env_id, n_envs=4, seed=args.seed, env_kwargs=env_kwargs)
    held = args.draws == "episode"
    model = PPO(SNNPolicy, env, policy_kwargs=policy_kwargs, n_steps=512, batch_size=256,
                learning_rate=1e-4, use_sde=held, seed=args.seed, verbose=1)
    model.policy.load_state_dict(trained.state_dict())  # start from the EM-trained actor
    model.learn(args.steps, callback=HeldDrawsPerEpisode() if held else None, progress_bar=False)
    model.save(args.out)
    save_policy(model.policy, policy_path, {"env_id": env_id, "env_kwargs": env_kwargs})
    print(f"saved {args.out}.zip (load with PPO.load) and {policy_path} (evaluate with "
          "examples/evaluate_policy.py --policy ...)")

    eval_env = gym.make(env_id, **env_kwargs)
    obs, _ = eval_env.reset(seed=123)
    done, steps, info = False, 0, {}
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = eval_env.step(action)
        done, steps = terminated or truncated, steps + 1
    print(f"one test flight: {steps} steps, success={info['success']}, side={info['side']}")


if __name__ == "__main__":
    main()
