"""``GenerativeTrainer``: fits a diffusion or flow-matching model by its denoising loss.

One loop, the same for both models: shuffle, and for each minibatch one AdamW step on the
mean of the model's per-point loss (:meth:`~snn_policy.generative.GenerativeModel.loss`: the
epsilon-prediction MSE of the diffusion model, the CFM loss of the flow model), in normalized
units. Nothing here is EM: these models have no likelihood to ascend, only their regression
loss, so the EM trainers' annealing and output start do not apply.

As the published diffusion policies train (D3IL's agents, Chi et al. 2023), the trainer can keep
an exponential moving average of the weights (``ema_decay``; torch's ``AveragedModel``),
updated after every step: validation, the epoch callback and the fitted model then use the
averaged weights. Targets are scaled to [-1, 1] by their range (Chi et al.) or z-scored
(``target_scaling="standard"``, D3IL).
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from typing import Any

import torch
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn
from tqdm.auto import tqdm

from snn_policy.checks import ArrayLike, as_tensor, check_positive_int
from snn_policy.generative import GenerativeModel
from snn_policy.generative_policy import GenerativePolicy
from snn_policy.optimization import check_optimizer_settings, decoupled_adamw, gradient_step


@dataclass
class GenerativeHistory:
    """Per-epoch record of :meth:`GenerativeTrainer.fit` (losses in normalized units).

    Attributes:
        loss: mean training loss over each epoch's minibatches, each before its update.
        validation_loss: mean held-out loss after each epoch, with the same noise and times
            at every evaluation (empty without validation data).
        epoch_seconds: wall-clock time of each epoch's updates.
        seed: the seed of the run's random draws (shuffles, noise, times).
    """

    loss: list[float] = field(default_factory=list)
    validation_loss: list[float] = field(default_factory=list)
    epoch_seconds: list[float] = field(default_factory=list)
    seed: int = 0

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serializable dict of the history."""
        return asdict(self)


TARGET_SCALINGS = ("range", "standard")


def _copy_parameters(source: torch.nn.Module, target: torch.nn.Module) -> None:
    """Copy ``source``'s parameters into ``target``'s (the same architecture)."""
    with torch.no_grad():
        for a, b in zip(source.parameters(), target.parameters(), strict=True):
            b.copy_(a)


@contextlib.contextmanager
def _averaged_weights(net: GenerativeModel, ema: AveragedModel | None) -> Iterator[None]:
    """``net`` with the averaged weights inside the block, its own again after it."""
    if ema is None:
        yield
        return
    own = [p.detach().clone() for p in net.parameters()]
    _copy_parameters(ema.module, net)
    try:
        yield
    finally:
        with torch.no_grad():
            for p, saved in zip(net.parameters(), own, strict=True):
                p.copy_(saved)


class GenerativeTrainer:
    """Trains a :class:`~snn_policy.DiffusionModel` or :class:`~snn_policy.FlowModel`.

    Args:
        lr: AdamW learning rate.
        weight_decay: decoupled weight decay of the weight matrices.
        batch_size: data points per step.
        seed: seed of the shuffles, noise and times; None draws one from torch's global
            generator (recorded in the history).
        device: device to train on; ``fit`` moves the model there.
        max_grad_norm: clip the gradient norm to this (None: no clipping).
        ema_decay: keep an exponential moving average of the weights with this decay per step,
            in (0, 1) (D3IL: 0.995), and fit the model to it; None: the last step's weights.
            The average starts at the weights after the first step.
        target_scaling: how ``fit`` normalizes the targets: ``"range"`` to [-1, 1] per
            dimension, or ``"standard"`` by their mean and std.

    Raises:
        ValueError: a bad setting.
    """

    def __init__(
        self,
        lr: float = 1e-3,
        weight_decay: float = 0.0,
        batch_size: int = 256,
        seed: int | None = None,
        device: torch.device | str = "cpu",
        max_grad_norm: float | None = 10.0,
        ema_decay: float | None = None,
        target_scaling: str = "range",
    ) -> None:
        check_optimizer_settings(lr, weight_decay, max_grad_norm)
        if ema_decay is not None and not (isinstance(ema_decay, (int, float))
                                          and math.isfinite(ema_decay) and 0 < ema_decay < 1):
            raise ValueError(f"ema_decay must be a number in (0, 1) or None, got {ema_decay!r}")
        if target_scaling not in TARGET_SCALINGS:
            raise ValueError(f"target_scaling must be one of {TARGET_SCALINGS}, got "
                             f"{target_scaling!r}")
        self.ema_decay = None if ema_decay is None else float(ema_decay)
        self.target_scaling = target_scaling
        self.lr = float(lr)
        self.weight_decay = float(weight_decay)
        self.batch_size = check_positive_int(batch_size, "batch_size")
        self.seed = seed
        self.device = torch.device(device)
        self.max_grad_norm = max_grad_norm

    def fit(
        self,
        model: GenerativeModel | GenerativePolicy,
        inputs: ArrayLike,
        targets: ArrayLike,
        epochs: int = 100,
        validation: tuple[ArrayLike, ArrayLike] | None = None,
        progress: bool = True,
        normalize_inputs: bool = False,
        normalize_targets: bool = True,
        callback: Callable[[int, GenerativeHistory], None] | None = None,
    ) -> GenerativeHistory:
        """Train ``model`` in place.

        Args:
            model: the model, or a :class:`~snn_policy.GenerativePolicy` (its ``model``
                is trained).
            inputs: ``(N, input_dim)`` (observations, flattened).
            targets: ``(N, d)`` (actions, flattened).
            epochs: passes over the data.
            validation: held-out ``(inputs, targets)``; the mean loss is recorded after each
                epoch.
            progress: show a progress bar.
            normalize_inputs: first set the input normalization to the mean and std of
                ``inputs``.
            normalize_targets: first set the target normalization from ``targets`` (by the
                trainer's ``target_scaling``; needed from scratch; pass False to continue
                training a fitted model).
            callback: called as ``callback(epoch, history)`` after each epoch (1-based).

        Returns:
            The :class:`GenerativeHistory`.

        Raises:
            TypeError: ``model`` is neither of these.
            ValueError: wrong shapes, non-finite data or bad settings.
            FloatingPointError: a non-finite loss (the model keeps the weights of the last
                finite step).
        """
        net = model.model if isinstance(model, GenerativePolicy) else model
        if not isinstance(net, GenerativeModel):
            raise TypeError(f"GenerativeTrainer trains a DiffusionModel, FlowModel or "
                            f"GenerativePolicy, got {type(model).__name__}")
        epochs = check_positive_int(epochs, "epochs")
        model.to(self.device)
        x, y = self._data(net, inputs, targets)
        held_out = None
        if validation is not None:
            if not isinstance(validation, (tuple, list)) or len(validation) != 2:
                raise ValueError("validation must be (inputs, targets)")
            held_out = self._data(net, validation[0], validation[1], "validation ")
        if normalize_inputs:
            net.set_input_normalization(x.mean(dim=0), x.std(dim=0, unbiased=False))
        if normalize_targets and self.target_scaling == "range":
            net.set_target_range(y.min(dim=0).values, y.max(dim=0).values)
        elif normalize_targets:
            net.set_target_normalization(y)
        seed = self.seed if self.seed is not None else int(torch.randint(0, 2**62, ()).item())
        generator = torch.Generator(device=self.device).manual_seed(seed)
        optimizer = decoupled_adamw(net.parameters(), self.lr, self.weight_decay)
        history = GenerativeHistory(seed=seed)
        ema = None if self.ema_decay is None else AveragedModel(
            net, multi_avg_fn=get_ema_multi_avg_fn(self.ema_decay))

        bar = tqdm(range(1, epochs + 1), desc=f"fit {type(net).__name__}", disable=not progress)
        for epoch in bar:
            net.train()
            start = time.perf_counter()
            total = self._train_epoch(net, optimizer, x, y, generator, epoch, ema)
            history.epoch_seconds.append(time.perf_counter() - start)
            history.loss.append(total / x.shape[0])
            postfix = {"loss": f"{history.loss[-1]:.4f}"}
            with _averaged_weights(net, ema):
                if held_out is not None:
                    history.validation_loss.append(self._mean_loss(net, *held_out, seed))
                    postfix["val_loss"] = f"{history.validation_loss[-1]:.4f}"
                bar.set_postfix(postfix)
                if callback is not None:
                    callback(epoch, history)
        if ema is not None:
            _copy_parameters(ema.module, net)
        net.eval()
        return history

    def evaluate(
        self, model: GenerativeModel | GenerativePolicy, inputs: ArrayLike, targets: ArrayLike
    ) -> float:
        """Mean loss of held-out data, with noise and times from ``seed`` (0 if None)."""
        net = model.model if isinstance(model, GenerativePolicy) else model
        return self._mean_loss(net, *self._data(net, inputs, targets), self.seed or 0)

    def _train_epoch(self, net: GenerativeModel, optimizer: torch.optim.Optimizer,
                     x: torch.Tensor, y: torch.Tensor, generator: torch.Generator,
                     epoch: int, ema: AveragedModel | None) -> float:
        """One shuffled pass of minibatch updates over ``x`` ``(N, input_dim)``, ``y`` ``(N, d)``.

        Returns:
            The sum over the rows of their minibatch's loss, each before its update.

        Raises:
            FloatingPointError: a minibatch's loss is not finite (nothing is updated by it).
        """
        order = torch.randperm(x.shape[0], generator=generator, device=self.device)
        total = 0.0
        for first in range(0, x.shape[0], self.batch_size):
            rows = order[first : first + self.batch_size]
            loss = net.loss(x[rows], y[rows], generator).mean()
            if not torch.isfinite(loss):
                raise FloatingPointError(f"non-finite loss in epoch {epoch}; lower the "
                                         "learning rate or check the data")
            gradient_step(optimizer, loss, self.max_grad_norm)
            if ema is not None:
                ema.update_parameters(net)
            total += float(loss.detach()) * len(rows)
        return total

    def _mean_loss(self, net: GenerativeModel, x: torch.Tensor, y: torch.Tensor,
                   seed: int) -> float:
        """Mean loss of ``(x, y)``, drawing the same noise and times at every call."""
        generator = torch.Generator(device=x.device).manual_seed(seed + 1)
        was_training = net.training
        net.eval()
        with torch.no_grad():
            total = sum(float(net.loss(x[i : i + self.batch_size], y[i : i + self.batch_size],
                                       generator).sum())
                        for i in range(0, x.shape[0], self.batch_size))
        net.train(was_training)
        return total / x.shape[0]

    def _data(self, net: GenerativeModel, inputs: ArrayLike, targets: ArrayLike,
              prefix: str = "") -> tuple[torch.Tensor, torch.Tensor]:
        """Validated tensors in the model's dtype, on its device."""
        ref = net.input_normalizer.mean
        x = as_tensor(inputs, f"{prefix}inputs", (net.input_dim,), ref.dtype, ref.device)
        y = as_tensor(targets, f"{prefix}targets", (net.output_dim,), ref.dtype, ref.device,
                      x.shape[0])
        return x, y
