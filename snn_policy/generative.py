"""The base of the generative peers: actions generated from Gaussian noise, given the input.

A :class:`GenerativeModel` represents p(y|x) as a map from noise z ~ N(0, I) to y, computed
by a few steps of one network f(y_t, t, x): an MLP on the concatenation of the noisy action
y_t, a sinusoidal embedding of the time t in [0, 1] and the normalized input x (plain, or with
residual blocks as D3IL's agents have, ``residual=True``). Subclasses say
what f predicts, what loss trains it and how the steps go:

- :class:`~snn_policy.DiffusionModel`: the noise (DDPM's epsilon), sampled by DDIM;
- :class:`~snn_policy.FlowModel`: the velocity of a straight path (conditional flow matching),
  sampled by Euler steps.

Both work in normalized units: inputs by a mean and std (``set_input_normalization``), targets
mapped to [-1, 1] per dimension by their range (``set_target_range``; Chi et al. 2023) or by a
mean and std (``set_target_normalization``; D3IL), both saved with the state dict and set from
the training data by :class:`~snn_policy.GenerativeTrainer`.
"""

from __future__ import annotations

import itertools
import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any

import torch
from torch import nn

from snn_policy.checks import ArrayLike, as_tensor, check_finite, check_positive_int
from snn_policy.network import SavableNetwork
from snn_policy.normalization import InputNormalizer

ACTIVATIONS: dict[str, type[nn.Module]] = {"mish": nn.Mish, "relu": nn.ReLU, "tanh": nn.Tanh}


class ResidualBlock(nn.Module):
    """``h + W2 act(W1 act(h))``: two pre-activation layers of one width and a skip.

    Args:
        width: the units of both layers.
        activation: the activation's class.
    """

    def __init__(self, width: int, activation: type[nn.Module]) -> None:
        super().__init__()
        self.layers = nn.Sequential(activation(), nn.Linear(width, width), activation(),
                                    nn.Linear(width, width))

    def forward(self, hidden: torch.Tensor) -> torch.Tensor:
        """``(N, width) -> (N, width)``."""
        return hidden + self.layers(hidden)


def denoising_network(n_in: int, n_out: int, hidden_sizes: tuple[int, ...], activation: str,
                      residual: bool) -> nn.Sequential:
    """The network f: an MLP, or a residual MLP of equal-width hidden layers in pairs.

    The residual MLP (the layout of D3IL's agents) is an input layer to the width, one
    :class:`ResidualBlock` per two hidden layers, and the activation and an output layer; so
    ``hidden_sizes = (128,) * 6`` gives 6 hidden layers of 128 in 3 blocks.

    Raises:
        ValueError: ``residual`` with hidden sizes that are not an even number of one width.
    """
    act = ACTIVATIONS[activation]
    if not residual:
        widths = (n_in, *hidden_sizes)
        layers: list[nn.Module] = []
        for a, b in itertools.pairwise(widths):
            layers += [nn.Linear(a, b), act()]
        return nn.Sequential(*layers, nn.Linear(widths[-1], n_out))
    if len(set(hidden_sizes)) != 1 or len(hidden_sizes) % 2:
        raise ValueError(f"a residual network needs an even number of hidden layers of one "
                         f"width (two per block), got hidden_sizes={hidden_sizes}")
    width = hidden_sizes[0]
    blocks = [ResidualBlock(width, act) for _ in range(len(hidden_sizes) // 2)]
    return nn.Sequential(nn.Linear(n_in, width), *blocks, act(), nn.Linear(width, n_out))


def sinusoidal_embedding(times: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal features of times in [0, 1], as DDPM embeds its timesteps.

    The angles are 1000 t times frequencies falling geometrically from 1 to 1/10000.

    Args:
        times: shape ``(N,)``.
        dim: number of features, even.

    Returns:
        ``(N, dim)``: the sines, then the cosines.
    """
    half = dim // 2
    frequencies = torch.exp(
        -math.log(10_000.0) * torch.arange(half, dtype=times.dtype, device=times.device) / half
    )
    angles = 1000.0 * times[:, None] * frequencies
    return torch.cat([angles.sin(), angles.cos()], dim=-1)


class GenerativeModel(SavableNetwork, ABC):
    """p(y|x) as noise mapped to y by a few steps of a denoising network.

    Args:
        input_dim: dimension of x.
        output_dim: dimension d of y.
        hidden_sizes: units per hidden layer of the network f.
        activation: ``"mish"`` (Chi et al. 2023), ``"relu"`` or ``"tanh"``.
        time_embedding_dim: sinusoidal features of the time t (even).
        n_steps: network evaluations per sample when :meth:`sample` is not told otherwise.
        residual: a residual MLP (:func:`denoising_network`) instead of a plain one.

    Raises:
        ValueError: a size that is not a positive integer, an odd ``time_embedding_dim``, an
            unknown activation, a bad ``n_steps``, or hidden sizes a residual network cannot
            take.
    """

    target_bound: torch.Tensor

    def __init__(
        self,
        input_dim: int,
        output_dim: int,
        hidden_sizes: Sequence[int],
        activation: str,
        time_embedding_dim: int,
        n_steps: int,
        residual: bool = False,
    ) -> None:
        super().__init__()
        self.input_dim = check_positive_int(input_dim, "input_dim")
        self.output_dim = check_positive_int(output_dim, "output_dim")
        self.hidden_sizes = tuple(check_positive_int(n, "hidden size") for n in hidden_sizes)
        if activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation {activation!r}; choose one of "
                             f"{sorted(ACTIVATIONS)}")
        self.activation = activation
        self.time_embedding_dim = check_positive_int(time_embedding_dim, "time_embedding_dim",
                                                     minimum=2)
        if self.time_embedding_dim % 2:
            raise ValueError(f"time_embedding_dim must be even, got {time_embedding_dim}")
        self.n_steps = self.check_steps(n_steps)
        self.input_normalizer = InputNormalizer(self.input_dim)
        self.target_normalizer = InputNormalizer(self.output_dim)
        # The largest |normalized target| of the training data: 1 for targets mapped from
        # their range, more for z-scored ones (a diffusion model clips its predicted clean
        # action to it).
        self.register_buffer("target_bound", torch.ones(()))
        self.residual = bool(residual)
        self.net = denoising_network(self.output_dim + self.time_embedding_dim + self.input_dim,
                                     self.output_dim, self.hidden_sizes, activation,
                                     self.residual)

    def check_steps(self, n_steps: int) -> int:
        """Return ``n_steps`` if this model can sample with that many steps, else raise.

        Raises:
            ValueError: ``n_steps`` is not an integer >= 1.
        """
        return check_positive_int(n_steps, "n_steps")

    def forward(
        self, noisy: torch.Tensor, times: torch.Tensor, inputs: torch.Tensor
    ) -> torch.Tensor:
        """The network's prediction f(y_t, t, x), in normalized units.

        Args:
            noisy: noisy actions y_t ``(N, d)``.
            times: t in [0, 1] ``(N,)``.
            inputs: normalized inputs x ``(N, input_dim)``.

        Returns:
            ``(N, d)``.
        """
        features = [noisy, sinusoidal_embedding(times, self.time_embedding_dim), inputs]
        return self.net(torch.cat(features, dim=-1))

    @abstractmethod
    def _loss(
        self, inputs: torch.Tensor, targets: torch.Tensor, generator: torch.Generator | None
    ) -> torch.Tensor:
        """The per-point loss ``(B,)`` of normalized ``inputs`` and ``targets``."""

    @abstractmethod
    def _generate(self, inputs: torch.Tensor, noise: torch.Tensor, n_steps: int) -> torch.Tensor:
        """Normalized actions ``(N, d)`` from ``noise`` ``(N, d)`` given normalized inputs."""

    def loss(
        self, inputs: ArrayLike, targets: ArrayLike, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """The training loss of each data point (differentiable), in normalized units.

        Args:
            inputs: raw inputs ``(B, input_dim)``.
            targets: raw targets ``(B, d)``.
            generator: source of the noise and times drawn for each point.

        Returns:
            Shape ``(B,)``.
        """
        x = self._inputs(inputs)
        y = self._targets(targets, x.shape[0])
        return self._loss(self.input_normalizer(x), self.target_normalizer(y), generator)

    def sample(
        self,
        inputs: ArrayLike,
        n: int = 1,
        generator: torch.Generator | None = None,
        n_steps: int | None = None,
    ) -> torch.Tensor:
        """Draw y ~ p(y|x): noise z ~ N(0, I), then :meth:`generate`.

        Args:
            inputs: shape ``(B, input_dim)``.
            n: samples per input.
            generator: source of the noise (default: torch's global generator); the steps
                draw nothing else, so a generator seeded alike gives the same samples.
            n_steps: network evaluations (default: the model's ``n_steps``).

        Returns:
            Shape ``(n, B, d)``.
        """
        check_positive_int(n, "n")
        x = self._inputs(inputs)
        noise = torch.randn((n, x.shape[0], self.output_dim), generator=generator,
                            dtype=x.dtype, device=x.device)
        return self.generate(x, noise, n_steps)

    @torch.no_grad()
    def generate(
        self, inputs: ArrayLike, noise: ArrayLike, n_steps: int | None = None
    ) -> torch.Tensor:
        """The actions that given noise maps to (a deterministic function; no gradient).

        Args:
            inputs: shape ``(B, input_dim)``.
            noise: z, shape ``(n, B, d)``.
            n_steps: network evaluations (default: the model's ``n_steps``).

        Returns:
            Shape ``(n, B, d)``.

        Raises:
            ValueError: wrong shapes, non-finite values or a bad ``n_steps``.
        """
        x = self._inputs(inputs)
        z = torch.as_tensor(noise, dtype=x.dtype, device=x.device)
        batch, d = x.shape[0], self.output_dim
        if z.ndim != 3 or tuple(z.shape[1:]) != (batch, d) or z.shape[0] == 0:
            raise ValueError(f"noise must have shape (n, {batch}, {d}) (samples, inputs, "
                             f"output_dim), got {tuple(z.shape)}")
        check_finite(z, "noise")
        steps = self.check_steps(self.n_steps if n_steps is None else n_steps)
        n = z.shape[0]
        rows = self.input_normalizer(x).repeat(n, 1)  # sample-major, as z.reshape below
        actions = self._generate(rows, z.reshape(n * batch, d), steps)
        scale = self.target_normalizer
        return (actions * scale.std + scale.mean).reshape(n, batch, d)

    def set_input_normalization(self, mean: ArrayLike, std: ArrayLike) -> None:
        """Normalize inputs as (x - mean) / std from now on (saved in the state dict).

        Args:
            mean: shape ``(input_dim,)``.
            std: shape ``(input_dim,)``.
        """
        self.input_normalizer.set_statistics(mean, std)

    def set_target_range(self, low: ArrayLike, high: ArrayLike) -> None:
        """Map targets from [low, high] to [-1, 1] per dimension from now on (saved).

        A dimension with ``high - low`` below 2e-6 (a constant target) is only shifted.

        Args:
            low: shape ``(d,)``.
            high: shape ``(d,)``, >= low.
        """
        low_t, high_t = (torch.as_tensor(v, dtype=self.target_normalizer.mean.dtype)
                         for v in (low, high))
        self.target_normalizer.set_statistics((low_t + high_t) / 2, (high_t - low_t) / 2)
        self.target_bound.fill_(1.0)

    def set_target_normalization(self, targets: torch.Tensor) -> None:
        """Normalize targets by the mean and std of ``targets`` from now on (saved; D3IL's).

        The bound a diffusion model clips its predicted clean action to becomes the largest
        |normalized target| of ``targets``.

        Args:
            targets: the training targets, ``(N, d)``.
        """
        self.target_normalizer.set_statistics(targets.mean(dim=0),
                                              targets.std(dim=0, unbiased=False))
        self.target_bound.fill_(float(self.target_normalizer(targets).abs().max()))

    def _load_from_state_dict(self, state_dict: dict[str, Any], prefix: str,
                              *args: Any, **kwargs: Any) -> None:
        # A model saved before the bound existed had its targets mapped to [-1, 1].
        state_dict.setdefault(prefix + "target_bound", torch.ones(()))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def _inputs(self, inputs: ArrayLike) -> torch.Tensor:
        ref = self.input_normalizer.mean
        return as_tensor(inputs, "inputs", (self.input_dim,), ref.dtype, ref.device)

    def _targets(self, targets: ArrayLike, n_rows: int) -> torch.Tensor:
        ref = self.input_normalizer.mean
        return as_tensor(targets, "targets", (self.output_dim,), ref.dtype, ref.device, n_rows)
