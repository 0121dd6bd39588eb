"""Recurrent hybrid stochastic networks (the paper's Section 3.1, recurrent form).

Hidden layer l at time t computes

    a_t^l = W^{l-1} h_t^{l-1} + b^{l-1} + H^l h_{t-1}^l,   h_t^0 = x_t,

and outputs h_t^l = (Bernoulli(sigmoid(a_t^l[:s_l])), f(a_t^l[s_l:])): every unit, stochastic or
deterministic, also sees the layer's own previous-step outputs, including the *sampled* states
of its Bernoulli units. A linear layer maps h_t^L to the mean of
p(u_t | h_{0:t}, x_{0:t}) = N(mu_t, diag(std)^2) (or per-step precisions from the data).
The state carried from step to step is the concatenation (h_t^1, ..., h_t^L), shape
``(..., state_dim)`` with ``state_dim = sum(hidden_sizes)``; before t = 0 it is
:meth:`RecurrentSNN.initial_state` (0 for deterministic units, 0.5 for Bernoulli units).

With ``recurrent=False`` there are no H matrices (H = 0) and the network is exactly the
feed-forward :class:`~snn_policy.SNN` with the same sizes, with the same parameter names, so a
state dict moves between the two (see :meth:`RecurrentSNN.from_snn`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple, cast

import numpy as np
import torch
from torch import nn

from snn_policy.checks import ArrayLike, as_tensor, check_positive_int
from snn_policy.network import (
    DIAGONAL,
    LEARNED,
    PREDICTED,
    HybridNetwork,
    bit_configurations,
)
from snn_policy.normalization import InputNormalizer
from snn_policy.sequences import as_sequence_tensor, lengths_mask, sequence_precision_factor
from snn_policy.smc import ParticleFilterResult, Resample, particle_filter, resample_threshold
from snn_policy.snn import SNN


class RecurrentStep(NamedTuple):
    """One time step for a batch of B sequences (e.g. the envs of a VecEnv).

    Attributes:
        means: Gaussian mean of the sampled configuration, ``(B, d)``.
        log_std: the model's output log std, ``(B, d)``.
        state: the new state (h_t^1, ..., h_t^L), ``(B, state_dim)``, the sampled 0/1
            stochastic states included.
        log_prob: log p(h_t | h_{t-1}, x_t) of the sampled stochastic states, ``(B,)``.
    """

    means: torch.Tensor
    log_std: torch.Tensor
    state: torch.Tensor
    log_prob: torch.Tensor


class RecurrentSNN(HybridNetwork):
    """Hybrid stochastic network with recurrent hidden layers and a Gaussian output.

    Layer l has ``hidden_sizes[l]`` units, the first ``stochastic_sizes[l]`` of them Bernoulli;
    each layer's pre-activation adds H^l times its own previous outputs (see the module docs).
    Particles (samples of the stochastic units) are a leading tensor dimension everywhere;
    time is a loop. Sequences are ``(B, T, dim)``.

    Args:
        input_dim: dimension of x_t.
        output_dim: dimension d of u_t.
        hidden_sizes: units per hidden layer, e.g. ``(20, 15)``.
        stochastic_sizes: Bernoulli units per hidden layer (same length), e.g. ``(0, 2)``.
        activation: ``"sigmoid"`` (the paper), ``"tanh"`` or ``"relu"`` for the
            deterministic units (the Bernoulli units always fire with probability sigmoid(a)).
        output_std: ``"learned"`` (one state-independent std per output dimension, a
            parameter) or a fixed float (in target units). Per-step target precisions replace it
            in the likelihood; the trainer then sets a learned std from their covariances.
        log_std_init: initial log std when ``output_std="learned"``.
        recurrent: False removes the recurrent weights (H = 0): a feed-forward SNN.
        persistence: a log-odds shift towards its previous value that every Bernoulli unit
            starts out with (see :meth:`from_snn`); ignored without recurrence. Trained from
            scratch on sides drawn once per sequence (``benchmarks/em_modes.py``, 5 seeds),
            the recurrent SNN kept its side through 88-91% of rollouts with 5, the default;
            0-4% with 0 and 38-60% with 3 (measured before the halving output init).
        max_enumeration_bits: exact enumeration of the stochastic paths of a sequence of
            T steps needs 2^(k T) paths (k Bernoulli units); it is refused when k T exceeds this.
    """

    _stochastic_index: torch.Tensor

    def __init__(
        self,
        input_dim: int,
        output_dim: int,
        hidden_sizes: Sequence[int],
        stochastic_sizes: Sequence[int],
        activation: str = "sigmoid",
        output_std: float | str = LEARNED,
        log_std_init: float = 0.0,
        recurrent: bool = True,
        max_enumeration_bits: int = 16,
        persistence: float = 5.0,
    ) -> None:
        super().__init__()
        self.input_dim = check_positive_int(input_dim, "input_dim")
        self.output_dim = check_positive_int(output_dim, "output_dim")
        self.recurrent = bool(recurrent)
        if output_std == PREDICTED:
            raise ValueError(
                "RecurrentSNN has no predicted std (output_std='predicted'); use 'learned' "
                "or a float"
            )
        self.input_normalizer = InputNormalizer(self.input_dim)
        self._init_hybrid_layers(hidden_sizes, stochastic_sizes, activation, output_std,
                                  log_std_init, max_enumeration_bits)
        self.recurrent_layers = nn.ModuleList(
            nn.Linear(n, n, bias=False) for n in (self.hidden_sizes if self.recurrent else ())
        )
        self._init_gaussian_output()
        offsets = [0, *torch.tensor(self.hidden_sizes).cumsum(0).tolist()]
        stochastic = [
            i
            for start, s in zip(offsets[:-1], self.stochastic_sizes, strict=True)
            for i in range(start, start + s)
        ]
        self.register_buffer("_stochastic_index", torch.tensor(stochastic, dtype=torch.long),
                             persistent=False)
        if not math.isfinite(persistence):
            raise ValueError(f"persistence must be finite, got {persistence}")
        self.persistence = float(persistence)
        if self.recurrent:
            self._set_persistence(self.persistence)

    def _set_persistence(self, persistence: float) -> None:
        """Shift every Bernoulli unit's log-odds by +-``persistence`` after a 1 / a 0."""
        with torch.no_grad():
            for layer, recurrent_layer in zip(self.hidden_layers, self.recurrent_maps,
                                              strict=False):
                units = torch.arange(layer.n_stochastic)
                recurrent_layer.weight[units, units] = 2.0 * persistence
                layer.linear.bias[units] -= persistence

    @classmethod
    def from_snn(cls, snn: SNN, recurrent: bool = True, persistence: float = 0.0) -> RecurrentSNN:
        """A recurrent SNN that starts as a copy of a (trained) feed-forward ``snn``.

        Same sizes, weights, output std and input normalization. With ``persistence`` 0 the
        recurrent weights H start at zero, so the new network's distribution over sequences
        is exactly that of the SNN applied step by step, until training moves H.

        Args:
            snn: the feed-forward network.
            recurrent: whether the copy has recurrent weights at all.
            persistence: a log-odds shift, towards its previous value, that every
                Bernoulli unit starts out with: its self-connection in H is ``2 persistence``
                and its bias moves by ``-persistence``, so its pre-activation moves by
                ``+persistence`` after a 1 and ``-persistence`` after a 0 (and by nothing at
                t = 0, where the state is 0.5). A prior for consistent decisions through time,
                which SMC-EM then adjusts.

        Raises:
            ValueError: the SNN has a full output covariance or a predicted std (the SNN's
                default), or ``persistence`` without recurrent weights.
        """
        if snn.output_std == PREDICTED:
            raise ValueError(
                "RecurrentSNN.from_snn needs an SNN with a learned or fixed output std; this "
                "one predicts a std per configuration (output_std='predicted', the SNN "
                "default): build the SNN with output_std='learned' to warm-start a recurrent "
                "SNN from it")
        if snn.output_covariance != DIAGONAL:
            raise ValueError(f"RecurrentSNN has a diagonal output covariance; the SNN has "
                             f"output_covariance={snn.output_covariance!r}")
        net = cls(
            snn.input_dim,
            snn.output_dim,
            snn.hidden_sizes,
            snn.stochastic_sizes,
            activation=snn.activation,
            output_std=snn.output_std,
            log_std_init=snn.log_std_init,
            recurrent=recurrent,
            persistence=persistence,
        ).to(dtype=snn.log_std.dtype, device=snn.log_std.device)
        missing, unexpected = net.load_state_dict(snn.state_dict(), strict=False)
        if unexpected or any(not key.startswith("recurrent_layers.") for key in missing):
            raise ValueError(f"state dicts do not match: {missing=}, {unexpected=}")
        if persistence and not recurrent:
            raise ValueError("persistence needs recurrent weights (recurrent=True)")
        with torch.no_grad():
            for recurrent_layer in net.recurrent_maps:
                nn.init.zeros_(recurrent_layer.weight)
        net._set_persistence(persistence)
        return net

    @property
    def recurrent_maps(self) -> list[nn.Linear]:
        """The recurrent weights H^l per layer (``recurrent_layers``; empty without H)."""
        return cast(list[nn.Linear], list(self.recurrent_layers))

    @property
    def input_shape(self) -> tuple[int, ...]:
        """Shape of one input step, ``(input_dim,)``."""
        return (self.input_dim,)

    @property
    def state_dim(self) -> int:
        """Width of the recurrent state, sum(hidden_sizes)."""
        return sum(self.hidden_sizes)

    def initial_state(self, batch_size: int) -> torch.Tensor:
        """The state before t = 0, ``(batch_size, state_dim)``.

        0 for deterministic units and 0.5 for Bernoulli units (their mean under a fair coin: no
        decision taken yet).
        """
        ref = self.log_std
        state = torch.zeros((batch_size, self.state_dim), dtype=ref.dtype, device=ref.device)
        state[:, self._stochastic_index] = 0.5
        return state

    def path_configurations(self, steps: int) -> torch.Tensor:
        """Every stochastic path of ``steps`` steps, ``(2^(k steps), k steps)``.

        Row c = bits of c (unit j of step t is bit t k + j).

        Raises:
            ValueError: if k * steps exceeds ``max_enumeration_bits``.
        """
        bits = self.n_stochastic * steps
        if bits > self.max_enumeration_bits:
            raise ValueError(
                f"exact enumeration of {self.n_stochastic} stochastic units over {steps} steps "
                f"needs 2^{bits} paths, above the limit 2^{self.max_enumeration_bits} "
                "(max_enumeration_bits); use a particle estimate (n_samples=M) instead"
            )
        return bit_configurations(bits, self.log_std)

    def stochastic_states(self, state: torch.Tensor) -> torch.Tensor:
        """The 0/1 Bernoulli states inside a state ``(..., state_dim)``, ``(..., k)``."""
        return state[..., self._stochastic_index]

    def project_inputs(self, inputs: torch.Tensor) -> torch.Tensor:
        """W^0 x + b^0 of normalized inputs ``(..., input_dim)``, computed once per sequence."""
        return self.hidden_layers[0].linear(inputs)

    def transition(
        self,
        projected: torch.Tensor,
        state: torch.Tensor,
        values: torch.Tensor | None = None,
        uniforms: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One step for S particles of B sequences.

        The stochastic states are given (``values``, enumeration) or drawn as
        ``uniforms < p`` (sampling; 0.5 gives the most probable state).

        Args:
            projected: :meth:`project_inputs` of x_t, ``(B, n_1)``.
            state: h_{t-1}, ``(S or 1, B, state_dim)``.
            values: 0/1 states ``(S, B or 1, k)``, or None.
            uniforms: uniforms in [0, 1) ``(S, B or 1, k)``, or None.

        Returns:
            The new state ``(S, B, state_dim)``, means ``(S, B, d)`` and
            log p(h_t | h_{t-1}, x_t) ``(S, B)``.
        """
        previous = state.split(self.hidden_sizes, dim=-1)
        outputs: list[torch.Tensor] = []
        out, log_prior = projected, projected.new_zeros(())
        recurrent_maps = self.recurrent_maps
        states = self._layer_states(values, uniforms)
        for index, (layer, (layer_values, layer_uniforms)) in enumerate(
                zip(self.hidden_layers, states, strict=True)):
            pre = projected if index == 0 else layer.linear(out)
            if self.recurrent:
                pre = pre + recurrent_maps[index](previous[index])
            out, log_prob = layer.activate(pre, values=layer_values, uniforms=layer_uniforms)
            outputs.append(out)
            if layer.n_stochastic > 0:
                log_prior = log_prior + log_prob
        means = self.output(out)
        shape = np.broadcast_shapes(means.shape[:-1], state.shape[:-1], log_prior.shape)
        new_state = torch.cat([o.expand(*shape, o.shape[-1]) for o in outputs], dim=-1)
        return new_state, means.expand(*shape, self.output_dim), log_prior.expand(shape)

    def step(
        self,
        inputs: ArrayLike,
        state: ArrayLike | None = None,
        generator: torch.Generator | None = None,
        deterministic: bool = False,
        uniforms: ArrayLike | None = None,
    ) -> RecurrentStep:
        """Advance B sequences by one step (online use: one row per env).

        Args:
            inputs: raw x_t, ``(B, input_dim)``.
            state: h_{t-1} ``(B, state_dim)`` from the previous step, or None at t = 0.
            generator: source of the Bernoulli draws.
            deterministic: every stochastic unit takes its more probable state.
            uniforms: ``(B, k)`` uniforms in [0, 1) driving the draws (replaces
                ``generator``; e.g. one generator per env).

        Returns:
            The :class:`RecurrentStep`.
        """
        ref = self.log_std
        x = as_tensor(inputs, "inputs", (self.input_dim,), ref.dtype, ref.device)
        batch = x.shape[0]
        h = self.initial_state(batch) if state is None else as_tensor(
            state, "state", (self.state_dim,), ref.dtype, ref.device, batch
        )
        k = self.n_stochastic
        if uniforms is not None:
            draws = as_tensor(uniforms, "uniforms", (k,), ref.dtype, ref.device, batch)
            if bool(((draws < 0) | (draws >= 1)).any()):
                raise ValueError("uniforms must lie in [0, 1)")
        elif deterministic:
            draws = torch.full((batch, k), 0.5, dtype=ref.dtype, device=ref.device)
        else:
            draws = torch.rand((batch, k), generator=generator, dtype=ref.dtype, device=ref.device)
        projected = self.project_inputs(self.input_normalizer(x))
        new_state, means, log_prob = self.transition(projected, h[None], uniforms=draws[None])
        return RecurrentStep(
            means[0], self.log_std.expand(batch, self.output_dim), new_state[0], log_prob[0]
        )

    def particle_filter(
        self,
        inputs: ArrayLike,
        targets: ArrayLike,
        n_samples: int | None = 100,
        target_precisions: ArrayLike | None = None,
        lengths: ArrayLike | None = None,
        resample: Resample = 0.5,
        generator: torch.Generator | None = None,
        track_paths: bool = False,
    ) -> ParticleFilterResult:
        """SIS/SIR over B sequences (see :mod:`snn_policy.smc`), or exact enumeration.

        Args:
            inputs: raw x, ``(B, T, input_dim)``; rows shorter than T are padded at the end
                (any finite values) and given by ``lengths``.
            targets: u, ``(B, T, d)``.
            n_samples: particles M, or None to enumerate all 2^(k T) paths exactly.
            target_precisions: per-step precisions ``(B, T, d, d)`` or ``(B, T, d)``
                replacing the model's std (padded steps are ignored).
            lengths: ``(B,)`` sequence lengths, or None for all T.
            resample: ``"never"`` (SIS), ``"always"``, or an ESS fraction in (0, 1].
            generator: source of the draws.
            track_paths: keep every particle's stochastic states in the result.
        """
        if n_samples is not None:
            check_positive_int(n_samples, "n_samples")
        threshold = resample_threshold(resample)
        ref = self.log_std
        x = as_sequence_tensor(inputs, "inputs", (self.input_dim,), ref.dtype, ref.device)
        batch_shape = (x.shape[0], x.shape[1])
        u = as_sequence_tensor(
            targets, "targets", (self.output_dim,), ref.dtype, ref.device, batch_shape
        )
        mask = lengths_mask(lengths, *batch_shape, device=ref.device)
        factor = None
        if target_precisions is not None:
            factor = sequence_precision_factor(target_precisions, mask, self.output_dim, ref.dtype)
        return particle_filter(
            self, x, u, factor, mask, n_samples, threshold, generator, track_paths=track_paths
        )

    def log_likelihood(
        self,
        inputs: ArrayLike,
        targets: ArrayLike,
        n_samples: int | None = 100,
        **options: Any,
    ) -> torch.Tensor:
        """Log p(u_{0:T} | x_{0:T}) per sequence, nats, ``(B,)``.

        With ``n_samples=M``: the SMC estimate, detached (its exponential is unbiased; the log
        is biased low, consistent as M grows). With ``n_samples=None``: exact and
        differentiable, by enumerating every stochastic path (2^(k T) <=
        2^max_enumeration_bits).

        Args:
            inputs: raw x, ``(B, T, input_dim)``.
            targets: u, ``(B, T, d)``.
            n_samples: particles M, or None to enumerate.
            **options: ``target_precisions``, ``lengths``, ``resample``, ``generator``, as
                :meth:`particle_filter` takes them.
        """
        return self.particle_filter(inputs, targets, n_samples, **options).log_likelihood

    def set_input_normalization(self, mean: ArrayLike, std: ArrayLike) -> None:
        """Normalize inputs as (x - mean) / std from now on (saved in the state dict).

        Args:
            mean: shape ``(input_dim,)``.
            std: shape ``(input_dim,)``.
        """
        self.input_normalizer.set_statistics(mean, std)
