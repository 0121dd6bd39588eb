"""Diffusion policy (Chi et al. 2023): a DDPM action head conditioned on the observation.

Training (DDPM, Ho et al. 2020): for a data point (x, y), draw a timestep k uniformly from
{0, ..., K - 1} and noise eps ~ N(0, I), noise the action as the forward process does,
y_k = sqrt(abar_k) y + sqrt(1 - abar_k) eps, and regress the network's prediction
eps_theta(y_k, k / K, x) on eps (mean squared error).

Sampling (DDIM, Song et al. 2021, eta = 0): from y ~ N(0, I) at k = K - 1, each of ``n_steps``
steps predicts the noise, hence the clean action (clipped to [-1, 1], the training range), and
moves to the next, less noisy timestep. With eta = 0 the chain draws nothing, so a sample is a
deterministic function of its initial noise. State-based diffusion policies sample with few
steps (D3IL: 4 to 16); here K = 16 timesteps by default, with a squared-cosine noise schedule
and "trailing" timestep spacing, so that every step count dividing K starts at the noisiest
timestep.

The forward process and the DDIM step are those of the ``diffusers`` library
(``DDIMScheduler``: ``add_noise``, ``set_timesteps``, ``step``; its ``add_noise`` is
``DDPMScheduler``'s), installed by the ``peers`` extra: ``pip install "snnpc[peers]"``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import torch

from snn_policy.checks import check_positive_int
from snn_policy.generative import GenerativeModel

if TYPE_CHECKING:
    from diffusers.schedulers.scheduling_ddim import DDIMScheduler


def ddim_scheduler(train_timesteps: int, clip: float = 1.0) -> DDIMScheduler:
    """The diffusers DDIM scheduler of K = ``train_timesteps`` timesteps used here.

    Squared-cosine betas (``"squaredcos_cap_v2"``), epsilon prediction, the predicted clean
    action clipped to [-clip, clip] (the normalized targets' bound), "trailing" spacing of the
    sampling timesteps.

    Raises:
        ImportError: diffusers is not installed.
    """
    try:
        from diffusers.schedulers.scheduling_ddim import DDIMScheduler
    except ImportError as error:
        raise ImportError('DiffusionModel needs diffusers: pip install "snnpc[peers]"') from error
    return DDIMScheduler(num_train_timesteps=train_timesteps, beta_schedule="squaredcos_cap_v2",
                         prediction_type="epsilon", clip_sample=True, clip_sample_range=clip,
                         timestep_spacing="trailing")


class DiffusionModel(GenerativeModel):
    """A DDPM over actions, conditioned on the input, sampled by DDIM (see the module docs).

    Args:
        input_dim: dimension of x.
        output_dim: dimension d of y.
        hidden_sizes: units per hidden layer of the noise-prediction MLP.
        activation: ``"mish"``, ``"relu"`` or ``"tanh"``.
        time_embedding_dim: sinusoidal features of the timestep (even).
        train_timesteps: K, the diffusion timesteps of training.
        n_steps: DDIM steps per sample by default; it must divide K.
        residual: a residual noise-prediction MLP (D3IL's layout, see
            :func:`snn_policy.generative.denoising_network`).

    Raises:
        ValueError: bad sizes, or an ``n_steps`` that does not divide ``train_timesteps``.
        ImportError: diffusers is not installed.
    """

    def __init__(
        self,
        input_dim: int,
        output_dim: int,
        hidden_sizes: Sequence[int] = (256, 256, 256),
        activation: str = "mish",
        time_embedding_dim: int = 32,
        train_timesteps: int = 16,
        n_steps: int = 16,
        residual: bool = False,
    ) -> None:
        self.train_timesteps = check_positive_int(train_timesteps, "train_timesteps")
        super().__init__(input_dim, output_dim, hidden_sizes, activation, time_embedding_dim,
                         n_steps, residual)
        self.scheduler = ddim_scheduler(self.train_timesteps)

    def check_steps(self, n_steps: int) -> int:
        """Return ``n_steps`` if it divides the training timesteps K, else raise.

        Raises:
            ValueError: ``n_steps`` is not an integer >= 1 or does not divide K.
        """
        check_positive_int(n_steps, "n_steps")
        if self.train_timesteps % n_steps:
            raise ValueError(f"n_steps must divide train_timesteps = {self.train_timesteps} "
                             f"(DDIM steps of equal length), got {n_steps}")
        return int(n_steps)

    def _loss(
        self, inputs: torch.Tensor, targets: torch.Tensor, generator: torch.Generator | None
    ) -> torch.Tensor:
        """Epsilon prediction: || eps_theta(y_k, k / K, x) - eps ||^2, per point ``(B,)``."""
        batch = targets.shape[0]
        noise = torch.randn(targets.shape, generator=generator, dtype=targets.dtype,
                            device=targets.device)
        timesteps = torch.randint(0, self.train_timesteps, (batch,), generator=generator,
                                  device=targets.device)
        # diffusers annotates the timesteps as an IntTensor; any integer tensor indexes them.
        noisy = self.scheduler.add_noise(targets, noise, timesteps)  # type: ignore[arg-type]
        predicted = self(noisy, timesteps.to(targets.dtype) / self.train_timesteps, inputs)
        return (predicted - noise).square().mean(dim=-1)

    def _generate(self, inputs: torch.Tensor, noise: torch.Tensor, n_steps: int) -> torch.Tensor:
        """``n_steps`` DDIM steps (eta = 0) from ``noise`` at the noisiest timestep.

        The predicted clean action is clipped to the training targets' bound (``target_bound``:
        [-1, 1] for targets mapped from their range).
        """
        bound = float(self.target_bound)
        if self.scheduler.config["clip_sample_range"] != bound:
            self.scheduler = ddim_scheduler(self.train_timesteps, bound)
        self.scheduler.set_timesteps(n_steps, device=noise.device)
        actions = noise
        for timestep in self.scheduler.timesteps:
            times = (timestep / self.train_timesteps).to(noise.dtype).expand(noise.shape[0])
            predicted_noise = self(actions, times, inputs)
            actions = self.scheduler.step(predicted_noise, int(timestep), actions,
                                          return_dict=False)[0]
        return actions
