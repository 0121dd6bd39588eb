"""The parts every network of the package shares.

The hybrid layer stack, the Gaussian output's standard deviation, the enumeration of Bernoulli
configurations, and saving and loading.

:class:`~snn_policy.SNN` and :class:`~snn_policy.RecurrentSNN` build the same stack of
:class:`~snn_policy.layers.HybridLayer` s and the same output std with these functions, so a
state dict moves between them (parameter names ``layers.<l>.linear.*``, ``output.*``,
``log_std``). :class:`SavableNetwork` gives a bare network SB3's persistence pattern: the
constructor's arguments (``_get_constructor_parameters``) and the state dict, in one file.
"""

from __future__ import annotations

import inspect
import itertools
import math
import os
from collections.abc import Sequence
from typing import Any, TypeVar, cast

import torch
from torch import nn

from snn_policy.checks import check_layer_sizes, check_positive_int
from snn_policy.gaussian import covariance_factors, covariance_scale_tril, diagonal_log_std
from snn_policy.io import write_atomic
from snn_policy.layers import HybridLayer, check_activation

LEARNED = "learned"
PREDICTED = "predicted"
DIAGONAL = "diagonal"
FULL = "full"
#: The clamp of a predicted log std (SNN and MDN heads).
LOG_STD_MIN, LOG_STD_MAX = -7.0, 5.0
FORMAT_VERSION = 1
#: Std of the weights from a hidden layer's Bernoulli units into the next hidden layer that
#: :meth:`HybridNetwork.initialize_bernoulli_fan_out` draws: large enough that the next layer
#: responds to the configurations non-additively.
BERNOULLI_FAN_OUT_STD = 1.0

#: The default layout of `SNN` and `SNNPolicy`: hidden layers (20, 15), three Bernoulli units in
#: the first, tanh deterministic units and a std predicted per configuration. Chosen by
#: ``benchmarks/snn_defaults.py``'s rule (the most cells passed against an MDN) among six
#: layouts on its selection suite of data shapes, and reported on its held-out suite
#: (``docs/em.md#the-default-layout``); the paper's layout (two units in the last layer,
#: sigmoid, one learned std) passed half as many held-out cells.
DEFAULT_HIDDEN_SIZES = (20, 15)
DEFAULT_BERNOULLI_UNITS = 3
DEFAULT_ACTIVATION = "tanh"
DEFAULT_OUTPUT_STD = PREDICTED

SelfSavableNetwork = TypeVar("SelfSavableNetwork", bound="SavableNetwork")


def default_stochastic_sizes(hidden_sizes: Sequence[int]) -> tuple[int, ...]:
    """The default layout's Bernoulli units per hidden layer.

    `DEFAULT_BERNOULLI_UNITS` in the first layer (all of it, if it is narrower), none after.
    """
    sizes = tuple(int(n) for n in hidden_sizes)
    if not sizes:
        return ()
    return (min(DEFAULT_BERNOULLI_UNITS, sizes[0]), *(0,) * (len(sizes) - 1))


def check_output_std(output_std: float | str) -> float | str:
    """Return ``"learned"``, ``"predicted"`` or a positive finite float, else ``ValueError``."""
    if output_std in (LEARNED, PREDICTED):
        return str(output_std)
    if isinstance(output_std, str) or not math.isfinite(float(output_std)) or output_std <= 0:
        raise ValueError(
            f"output_std must be 'learned', 'predicted' or a float > 0, got {output_std!r}"
        )
    return float(output_std)


def check_output_covariance(output_covariance: str, output_std: float | str) -> str:
    """Return ``"diagonal"`` or ``"full"``, else ``ValueError``.

    A full covariance's off-diagonal factor is learned like the std, so it needs a learned or
    predicted ``output_std``.
    """
    if output_covariance not in (DIAGONAL, FULL):
        raise ValueError(f"output_covariance must be 'diagonal' or 'full', got "
                         f"{output_covariance!r}")
    if output_covariance == FULL and output_std not in (LEARNED, PREDICTED):
        raise ValueError(f"output_covariance='full' learns the covariance's factor and needs "
                         f"output_std 'learned' or 'predicted', got {output_std!r}")
    return str(output_covariance)


def hybrid_layers(
    input_dim: int,
    hidden_sizes: Sequence[int],
    stochastic_sizes: Sequence[int],
    activation: str,
) -> nn.ModuleList:
    """The hidden layers of a hybrid network.

    Layer l has ``hidden_sizes[l]`` units, the first ``stochastic_sizes[l]`` of them Bernoulli.

    Args:
        input_dim: width of the first layer's input.
        hidden_sizes: units per layer (checked by the caller).
        stochastic_sizes: Bernoulli units per layer, same length.
        activation: the deterministic units' activation.

    Returns:
        The :class:`~snn_policy.layers.HybridLayer` s in order.
    """
    widths = (input_dim, *hidden_sizes)
    return nn.ModuleList(
        HybridLayer(n_in, n_out, s, activation)
        for n_in, n_out, s in zip(widths[:-1], widths[1:], stochastic_sizes, strict=True)
    )


def register_log_std(
    module: nn.Module, output_dim: int, output_std: float | str, log_std_init: float
) -> None:
    """Give ``module`` its state-independent output log std, ``module.log_std`` ``(d,)``.

    Args:
        module: the network.
        output_dim: d.
        output_std: ``"learned"`` or ``"predicted"`` (a parameter starting at
            ``log_std_init``; for ``"predicted"`` the base that a head adds to) or a fixed
            float (a buffer holding its log).
        log_std_init: the learned log std's initial value.
    """
    if output_std in (LEARNED, PREDICTED):
        module.log_std = nn.Parameter(torch.full((output_dim,), float(log_std_init)))
    else:
        module.register_buffer("log_std", torch.full((output_dim,), math.log(float(output_std))))


def zero_linear(n_in: int, n_out: int) -> nn.Linear:
    """A linear layer with zero weights and bias: a head that starts by adding nothing."""
    layer = nn.Linear(n_in, n_out)
    nn.init.zeros_(layer.weight)
    nn.init.zeros_(layer.bias)
    return layer


def bit_configurations(bits: int, like: torch.Tensor) -> torch.Tensor:
    """Every assignment of ``bits`` binary units, ``(2^bits, bits)``.

    Row c holds the bits of c (unit j is bit j), in the dtype and on the device of ``like``.
    """
    codes = torch.arange(2**bits, device=like.device)[:, None]
    return ((codes >> torch.arange(bits, device=like.device)) & 1).to(like.dtype)


def architecture(net: SavableNetwork) -> dict[str, Any]:
    """The constructor arguments of ``net`` less its input and output widths.

    That is what a policy that builds the network from its spaces saves of it.
    """
    params = net._get_constructor_parameters()
    for name in ("input_dim", "output_dim"):
        params.pop(name)
    return params


class SavableNetwork(nn.Module):
    """A network saved as its constructor's arguments and its state dict (SB3's pattern).

    A subclass keeps every constructor argument as an attribute of the same name (checked
    values, e.g. ``hidden_sizes`` as a tuple), so :meth:`_get_constructor_parameters` reads
    them back and ``type(net)(**params)`` rebuilds the architecture.
    """

    def _get_constructor_parameters(self) -> dict[str, Any]:
        """The keyword arguments that rebuild this network's architecture.

        Raises:
            AttributeError: a constructor argument is not kept as an attribute.
        """
        names = list(inspect.signature(type(self).__init__).parameters)[1:]
        missing = [name for name in names if not hasattr(self, name)]
        if missing:
            raise AttributeError(f"{type(self).__name__} does not keep its constructor "
                                 f"arguments {missing} as attributes")
        return {name: getattr(self, name) for name in names}

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the constructor arguments and weights to ``path`` (torch format), atomically.

        Args:
            path: the file to write; an existing file is replaced.
        """
        data = {
            "class": type(self).__qualname__,
            "format_version": FORMAT_VERSION,
            "constructor": self._get_constructor_parameters(),
            "state_dict": self.state_dict(),
        }
        write_atomic(path, lambda tmp: torch.save(data, tmp))

    @classmethod
    def load(
        cls: type[SelfSavableNetwork],
        path: str | os.PathLike[str],
        device: torch.device | str = "cpu",
    ) -> SelfSavableNetwork:
        """Read a network written by :meth:`save` of the same class.

        Args:
            path: the file.
            device: where to put the weights.

        Returns:
            The network, in eval mode.

        Raises:
            ValueError: the file holds another class or format, or does not match it.
        """
        data = torch.load(path, map_location=device, weights_only=True)
        if not isinstance(data, dict) or data.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"{os.fspath(path)} is not a saved snn_policy network (format "
                             f"version {FORMAT_VERSION})")
        if data.get("class") != cls.__qualname__:
            raise ValueError(f"{os.fspath(path)} holds a {data.get('class')}, not a "
                             f"{cls.__qualname__}; load it with {data.get('class')}.load")
        net = cls(**data["constructor"])
        net.load_state_dict(data["state_dict"])
        return net.to(device).eval()


class HybridNetwork(SavableNetwork):
    """What every hybrid network keeps: architecture, hidden layers, Gaussian output.

    The architecture arguments are kept checked, and the output has a state-independent std.

    A subclass sets ``input_dim`` and ``output_dim``, then calls
    :meth:`_init_hybrid_layers` and :meth:`_init_gaussian_output` (in that order, with any
    layers of its own in between), so that the parameter names are shared (a state dict moves
    between :class:`~snn_policy.SNN` and :class:`~snn_policy.RecurrentSNN`).
    """

    input_dim: int
    output_dim: int
    hidden_sizes: tuple[int, ...]
    stochastic_sizes: tuple[int, ...]
    activation: str
    output_std: float | str
    output_covariance: str
    log_std_init: float
    max_enumeration_bits: int
    layers: nn.ModuleList
    output: nn.Linear
    log_std: torch.Tensor
    tril: nn.Parameter | None

    @property
    def n_stochastic(self) -> int:
        """k, the number of Bernoulli units (per time step, for a recurrent network)."""
        return sum(self.stochastic_sizes)

    @property
    def stochastic(self) -> bool:
        """Whether the network has Bernoulli units (more than one configuration)."""
        return self.n_stochastic > 0

    def learned_log_std(self) -> nn.Parameter | None:
        """The output log std ``(d,)`` if it is learned (a parameter), else None."""
        return self.log_std if isinstance(self.log_std, nn.Parameter) else None

    @torch.no_grad()
    def set_output_std(self, log_std: torch.Tensor) -> None:
        """Make the std ``exp(log_std)`` ``(d,)`` for every input and configuration.

        The learned log std is set, a predicted std's head and a full covariance's
        off-diagonal factor zeroed; a fixed std stays (see
        `snn_policy.ConditionalGaussianMixture.set_output_std`).
        """
        learned = self.learned_log_std()
        if learned is None:
            return
        learned.copy_(log_std)
        self._zero_heads()

    @torch.no_grad()
    def set_output_covariance(self, covariance: torch.Tensor) -> None:
        """Make the covariance ``covariance`` ``(d, d)`` for every input and configuration.

        What the trainers call after fitting with target precisions, with the targets' mean
        covariance: the std is set to the square roots of its diagonal, or, with a full
        covariance, the std and ``tril`` to its Cholesky factor
        (:func:`~snn_policy.gaussian.covariance_factors`), the heads zeroed.
        """
        if self.tril is None:
            self.set_output_std(diagonal_log_std(covariance))
            return
        log_std, entries = covariance_factors(covariance)
        self.set_output_std(log_std)
        self.tril.copy_(entries)

    @torch.no_grad()
    def copy_output_noise(self, other: HybridNetwork) -> None:
        """Take ``other``'s output noise as far as it does not depend on the input.

        Its learned std and, with a full covariance, its factor ``tril`` are copied, and this
        network's heads zeroed: after `set_output_covariance` (the trainers' last step with
        target precisions) ``other``'s noise is exactly that. Checkpoints saved during training
        take it, so that they sample with the noise the trained model ends with.

        Raises:
            ValueError: if ``other`` has another output size or covariance kind.
        """
        if (other.output_dim, other.output_covariance) != (self.output_dim,
                                                           self.output_covariance):
            raise ValueError(f"cannot copy the output noise of a network with output_dim "
                             f"{other.output_dim} and output_covariance "
                             f"{other.output_covariance!r} into one with {self.output_dim} and "
                             f"{self.output_covariance!r}")
        self.set_output_std(other.log_std.detach())
        if self.tril is not None and other.tril is not None:
            self.tril.copy_(other.tril)

    def _zero_heads(self) -> None:
        """Zero a predicted std's head and a full covariance's factor: the std alone is left."""
        for head in (self.log_std_head, self.tril_head):
            if head is not None:
                head.weight.zero_()
                head.bias.zero_()
        if self.tril is not None:
            self.tril.zero_()

    def initialize_output(
        self, mean: torch.Tensor, std: torch.Tensor, generator: torch.Generator
    ) -> None:
        """Start the output from the targets: a data-driven initialization for EM.

        The output bias is set to the targets' ``mean``, a learned log std to ``log std``
        (a predicted std's head and a full covariance's factor restart at zero, so the
        covariance starts diagonal and the same for every input), and the weights from the
        last hidden layer's Bernoulli units to the output are drawn from N(0, std^2), so that
        the configurations' means start spread over the targets (with the default small
        weights they start on top of each other, and EM then stays at the symmetric
        solution; see :mod:`snn_policy.annealing`).

        Args:
            mean: the targets' mean, ``(d,)``.
            std: the targets' std, ``(d,)``.
            generator: source of the weight draws.
        """
        with torch.no_grad():
            self.output.bias.copy_(mean)
            log_std = self.learned_log_std()
            if log_std is not None:
                log_std.copy_(torch.log(std))
            self._zero_heads()
            units = self.stochastic_sizes[-1]
            if units:
                signs = torch.randint(0, 2, (self.output_dim, units), generator=generator,
                                      device=mean.device).to(mean.dtype) * 2 - 1
                ladder = 0.5 ** torch.arange(units, dtype=mean.dtype, device=mean.device)
                self.output.weight[:, :units] = signs * std[:, None] * ladder

    def initialize_bernoulli_fan_out(
        self, generator: torch.Generator, std: float = BERNOULLI_FAN_OUT_STD
    ) -> None:
        """Draw the weights from Bernoulli units into the next hidden layer from N(0, std^2).

        The trainers call it before training from scratch (``EMTrainer(fan_out_std=1.0)``,
        the default, with ``init_output``). With PyTorch's default small weights the layer
        after a stochastic layer is nearly linear in the units' states, so the
        configurations' means are nearly additive, ``f(x) + sum_j w_j h_j``: k units place
        their 2^k means as a projected hypercube, and on a ring of data two of eight
        configurations sat at its centre, where no data reaches them. Unit-scale weights give
        every configuration its own hidden pattern, so the output layer can place each mean
        on its own. What it measures like, on the probes and on Table 1, is in
        ``docs/em.md``; Bernoulli units in the last hidden layer have no next layer and are
        left alone.

        Args:
            generator: source of the draws.
            std: the weights' std, > 0.
        """
        if not (math.isfinite(std) and std > 0):
            raise ValueError(f"fan-out std must be a finite number > 0, got {std!r}")
        with torch.no_grad():
            for layer, following in itertools.pairwise(self.hidden_layers):
                if layer.n_stochastic:
                    weight = following.linear.weight[:, :layer.n_stochastic]
                    weight.copy_(std * torch.randn(weight.shape, generator=generator,
                                                   dtype=weight.dtype, device=weight.device))

    @property
    def hidden_layers(self) -> list[HybridLayer]:
        """The hidden layers in order (``layers``, typed)."""
        return cast(list[HybridLayer], list(self.layers))

    def _layer_states(
        self, values: torch.Tensor | None, uniforms: torch.Tensor | None
    ) -> list[tuple[torch.Tensor | None, torch.Tensor | None]]:
        """Each hidden layer's share ``(values, uniforms)`` of the stochastic states.

        Args:
            values: given 0/1 states of all k units ``(..., k)``, or None.
            uniforms: uniforms ``(..., k)`` that draw them, or None.

        Returns:
            One pair per layer, each ``(..., s_l)`` or None (None for both where s_l = 0).
        """
        parts: list[tuple[torch.Tensor | None, torch.Tensor | None]] = []
        start = 0
        for s in self.stochastic_sizes:
            window = slice(start, start + s)
            start += s
            parts.append((None if s == 0 or values is None else values[..., window],
                          None if s == 0 or uniforms is None else uniforms[..., window]))
        return parts

    def _init_hybrid_layers(
        self,
        hidden_sizes: Sequence[int],
        stochastic_sizes: Sequence[int] | None,
        activation: str,
        output_std: float | str,
        log_std_init: float,
        max_enumeration_bits: int,
        output_covariance: str = DIAGONAL,
    ) -> None:
        """Check and keep the architecture arguments, then create the hidden layers.

        Args:
            hidden_sizes: units per hidden layer.
            stochastic_sizes: Bernoulli units per hidden layer (same length); None: the
                default layout's (`default_stochastic_sizes`).
            activation: the deterministic units' activation.
            output_std: ``"learned"``, ``"predicted"`` or a fixed float.
            log_std_init: initial log std when learned.
            max_enumeration_bits: the most Bernoulli bits enumerated exactly.
            output_covariance: ``"diagonal"`` or ``"full"``.
        """
        if stochastic_sizes is None:
            stochastic_sizes = default_stochastic_sizes(hidden_sizes)
        self.hidden_sizes, self.stochastic_sizes = check_layer_sizes(hidden_sizes,
                                                                     stochastic_sizes)
        self.activation = check_activation(activation)
        self.output_std = check_output_std(output_std)
        self.output_covariance = check_output_covariance(output_covariance, self.output_std)
        self.log_std_init = float(log_std_init)
        self.max_enumeration_bits = check_positive_int(
            max_enumeration_bits, "max_enumeration_bits", minimum=0
        )
        self.layers = hybrid_layers(self.input_dim, self.hidden_sizes, self.stochastic_sizes,
                                    self.activation)

    def _init_gaussian_output(self) -> None:
        """Create ``output``, ``log_std``, ``log_std_head``, ``tril`` and ``tril_head``.

        ``output`` maps the last hidden layer to the Gaussian mean. For
        ``output_std="predicted"``, ``log_std_head`` maps it to an offset of the log std,
        starting at zero; otherwise it is None. For ``output_covariance="full"``, ``tril``
        holds the d(d-1)/2 entries below the diagonal of the covariance's unit factor
        (:func:`~snn_policy.gaussian.covariance_scale_tril`), starting at zero, and with a
        predicted std (and d > 1) ``tril_head`` adds a linear function of the last hidden
        layer to them, starting at zero; otherwise both are None.
        """
        width = self.hidden_sizes[-1]
        self.output = nn.Linear(width, self.output_dim)
        register_log_std(self, self.output_dim, self.output_std, self.log_std_init)
        self.log_std_head: nn.Linear | None = None
        if self.output_std == PREDICTED:
            self.log_std_head = zero_linear(width, self.output_dim)
        entries = self.output_dim * (self.output_dim - 1) // 2
        self.tril = None
        self.tril_head: nn.Linear | None = None
        if self.output_covariance == FULL:
            self.tril = nn.Parameter(torch.zeros(entries))
            if self.output_std == PREDICTED and entries:
                self.tril_head = zero_linear(width, entries)

    def _output_scale_tril(self, hidden: torch.Tensor, log_std: torch.Tensor
                           ) -> torch.Tensor | None:
        """A full covariance's lower Cholesky factor ``(d, d)`` or ``(..., d, d)``, else None.

        Args:
            hidden: the last hidden layer's outputs ``(..., n)``.
            log_std: the output log std, ``(d,)`` or ``(..., d)`` (:meth:`_output_log_std`).
        """
        if self.tril is None:
            return None
        entries = self.tril if self.tril_head is None else self.tril + self.tril_head(hidden)
        return covariance_scale_tril(log_std, entries)

    def _output_log_std(self, hidden: torch.Tensor) -> torch.Tensor:
        """The output log std: ``log_std`` ``(d,)``, or with a head ``(..., d)``.

        With a head it is ``log_std + log_std_head(hidden)`` for the last hidden layer's
        outputs ``hidden`` ``(..., n)``, clamped to [LOG_STD_MIN, LOG_STD_MAX].
        """
        if self.log_std_head is None:
            return self.log_std
        return (self.log_std + self.log_std_head(hidden)).clamp(LOG_STD_MIN, LOG_STD_MAX)
