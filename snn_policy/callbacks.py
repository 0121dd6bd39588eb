"""``HeldDrawsPerEpisode``: an SB3 callback that holds an SNN's draws for each episode."""

from __future__ import annotations

import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback

from snn_policy.policy import SNNPolicy


class HeldDrawsPerEpisode(BaseCallback):
    """Hold each env's Bernoulli draws for its whole episode in PPO/A2C rollouts.

    With ``use_sde=True`` an :class:`~snn_policy.SNNPolicy` holds one uniform per env and
    Bernoulli unit from one ``reset_noise`` to the next: each rollout's start and every
    ``sde_sample_freq`` steps, which know nothing of episodes. This callback makes the draws
    follow the episodes instead: an env's uniforms are redrawn after the step that ends its
    episode (``dones``), and those the algorithm redraws at a rollout's start are put back, so
    an episode that spans two rollouts (or two calls of ``learn`` with
    ``reset_num_timesteps=False``) keeps its draw. Every episode then flies one draw, as
    with ``SNNPolicy.predict(hold_draws=True)`` and the pipeline's ``--snn-draws episode``. New
    rows come from torch's global generator, as ``reset_noise`` draws them.

    Raises:
        ValueError: at the training's start, if the model's policy is not an ``SNNPolicy``
            with ``use_sde=True``, or the algorithm redraws every ``sde_sample_freq > 0``
            steps.
    """

    def __init__(self, verbose: int = 0) -> None:
        super().__init__(verbose)
        self._kept: torch.Tensor | None = None

    def _policy(self) -> SNNPolicy:
        policy = self.model.policy
        assert isinstance(policy, SNNPolicy)  # checked at the training's start
        return policy

    def _on_training_start(self) -> None:
        policy = self.model.policy
        if not (isinstance(policy, SNNPolicy) and policy.use_sde):
            raise ValueError("HeldDrawsPerEpisode redraws an SNNPolicy's held draws and needs "
                             "SNNPolicy with use_sde=True (PPO(..., use_sde=True))")
        if getattr(self.model, "sde_sample_freq", -1) > 0:
            raise ValueError("HeldDrawsPerEpisode holds the draws for each episode; "
                             f"sde_sample_freq={self.model.sde_sample_freq} would redraw them "
                             "every so many steps: use sde_sample_freq=-1")
        # A `learn` that goes on with the envs' episodes (reset_num_timesteps=False) keeps the
        # draws they fly with, whichever callback held them; one that reset the envs starts
        # with the draws the first rollout's reset_noise gives.
        starts = getattr(self.model, "_last_episode_starts", None)
        going_on = starts is not None and not np.all(starts)
        self._kept = policy.action_dist.held_uniforms if going_on else None

    def _on_rollout_start(self) -> None:
        held = self._policy().action_dist.held_uniforms
        if self._kept is not None and held is not None and self._kept.shape == held.shape:
            self._policy().action_dist.hold_uniforms(self._kept)

    def _on_rollout_end(self) -> None:
        self._kept = self._policy().action_dist.held_uniforms

    def _on_step(self) -> bool:
        distribution = self._policy().action_dist
        held = distribution.held_uniforms
        dones = np.asarray(self.locals["dones"], dtype=bool)
        if held is not None and len(held) == len(dones) and dones.any():
            rows = torch.as_tensor(np.flatnonzero(dones), device=held.device)
            held = held.clone()  # the old tensor may be kept elsewhere: never write into it
            held[rows] = torch.rand((len(rows), held.shape[1]), device=held.device,
                                    dtype=held.dtype)
            distribution.hold_uniforms(held)
        return True
