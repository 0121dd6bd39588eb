"""Flow matching (Lipman et al. 2023; rectified flow, Liu et al. 2023) over actions.

Training (conditional flow matching on straight paths): for a data point (x, y), draw noise
z ~ N(0, I) and a time t ~ U(0, 1), take the point y_t = (1 - t) z + t y of the straight path
from the noise to the action, and regress the network's velocity v_theta(y_t, t, x) on that
path's velocity y - z (mean squared error).

Sampling: integrate dy/dt = v_theta(y, t, x) from y_0 = z ~ N(0, I) at t = 0 to t = 1 with
``n_steps`` Euler steps. A sample is a deterministic function of its noise. One step gives
z + v(z, 0, x), which for the ideal field is E[y|x], the conditional mean: for multi-modal
data it lies between the modes, so such data needs several steps (on two sharp modes 33
noise stds apart, Euler steps along the exact field leave 77% of the samples between the modes
with 2 steps, 12% with 4, 0.4% with 8; a learned field needs about 16, the default).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from snn_policy.generative import GenerativeModel


class FlowModel(GenerativeModel):
    """A flow-matching model of actions, conditioned on the input (see the module docs).

    Args:
        input_dim: dimension of x.
        output_dim: dimension d of y.
        hidden_sizes: units per hidden layer of the velocity MLP.
        activation: ``"mish"``, ``"relu"`` or ``"tanh"``.
        time_embedding_dim: sinusoidal features of the time (even).
        n_steps: Euler steps per sample by default.
        residual: a residual velocity MLP (see :func:`snn_policy.generative.denoising_network`).

    Raises:
        ValueError: bad sizes or ``n_steps``.
    """

    def __init__(
        self,
        input_dim: int,
        output_dim: int,
        hidden_sizes: Sequence[int] = (256, 256, 256),
        activation: str = "mish",
        time_embedding_dim: int = 32,
        n_steps: int = 16,
        residual: bool = False,
    ) -> None:
        super().__init__(input_dim, output_dim, hidden_sizes, activation, time_embedding_dim,
                         n_steps, residual)

    def _loss(
        self, inputs: torch.Tensor, targets: torch.Tensor, generator: torch.Generator | None
    ) -> torch.Tensor:
        """The CFM loss || v_theta(y_t, t, x) - (y - z) ||^2, per point ``(B,)``."""
        noise = torch.randn(targets.shape, generator=generator, dtype=targets.dtype,
                            device=targets.device)
        times = torch.rand(targets.shape[0], generator=generator, dtype=targets.dtype,
                           device=targets.device)
        noisy = (1 - times[:, None]) * noise + times[:, None] * targets
        predicted = self(noisy, times, inputs)
        return (predicted - (targets - noise)).square().mean(dim=-1)

    def _generate(self, inputs: torch.Tensor, noise: torch.Tensor, n_steps: int) -> torch.Tensor:
        """``n_steps`` Euler steps of dy/dt = v_theta(y, t, x) from ``noise`` at t = 0 to 1."""
        actions = noise
        for step in range(n_steps):
            times = torch.full((noise.shape[0],), step / n_steps, dtype=noise.dtype,
                               device=noise.device)
            actions = actions + self(actions, times, inputs) / n_steps
        return actions
