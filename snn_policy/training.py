"""The EM trainers' shared base: :class:`Trainer` (settings, ``fit``, ``evaluate``).

:class:`~snn_policy.EMTrainer` (feed-forward, one data point at a time) and
:class:`~snn_policy.SMCEMTrainer` (recurrent, whole sequences) differ in how they build the EM
surrogate of a batch; both then take the same gradient step (:mod:`snn_policy.optimization`)
and run the same epoch loop (:mod:`snn_policy.epochs`: progress bar, validation, early
stopping, callback, recorded in a :class:`TrainingHistory`), checked after every epoch for a
collapse of the fit (:mod:`snn_policy.collapse`). The names of those modules stay importable
from here.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable
from functools import partial
from typing import Any, Generic, NamedTuple, Protocol, TypeVar

import torch
from torch import nn

from snn_policy.annealing import OutputAnnealing, annealed_factor, factor_variances
from snn_policy.checks import ArrayLike, check_positive_int
from snn_policy.collapse import (
    COLLAPSE_EPOCHS,
    COLLAPSE_POINTS,
    HeldFit,
    climbed_back,
    equal_states,
    state_copy,
)
from snn_policy.collapse import collapsed as collapsed
from snn_policy.epochs import Fault, TrainingHistory, run_epochs
from snn_policy.optimization import LR_SCHEDULES as LR_SCHEDULES
from snn_policy.optimization import (
    check_fan_out_std,
    check_lr_schedule,
    check_optimizer_settings,
    decoupled_adamw,
    learning_rate_scheduler,
)


class TrainedModel(Protocol):
    """What the trainer base needs of its view of a model."""

    @property
    def stochastic(self) -> bool:
        """Whether the model has more than one hidden configuration (it is annealed)."""

    def set_input_normalization(self, mean: ArrayLike, std: ArrayLike) -> None:
        """Normalize flattened inputs by ``mean`` and ``std`` from now on."""

    def learned_log_std(self) -> nn.Parameter | None:
        """The learned state-independent output log std ``(d,)``, or None."""

    def set_output_covariance(self, covariance: torch.Tensor) -> None:
        """Make a learned or predicted output covariance ``(d, d)`` everywhere."""

    def initialize_output(
        self, mean: torch.Tensor, std: torch.Tensor, generator: torch.Generator
    ) -> None:
        """Set the output layer from the targets' ``mean`` and ``std`` ``(d,)``."""

    def initialize_bernoulli_fan_out(self, generator: torch.Generator, std: float) -> None:
        """Draw the weights from Bernoulli units into the next hidden layer from N(0, std^2).

        Nothing to do for a model whose Bernoulli units (if any) are all in its last layer.
        """


class TrainingData(Protocol):
    """What the trainer base needs of its validated data."""

    @property
    def factor(self) -> torch.Tensor | None:
        """The targets' precision factors, or None (the model's own std)."""


ViewT = TypeVar("ViewT", bound=TrainedModel)
DataT = TypeVar("DataT", bound=TrainingData)


class BatchObjective(NamedTuple):
    """The EM quantities of one batch, per data point (nats).

    Attributes:
        surrogate: sum_s w_s [log p(y|h_s, x) + log p(h_s|x)], shape ``(B,)``,
            differentiable with the weights w held constant.
        log_likelihood: log p(y|x), exact or the importance estimate, shape ``(B,)``,
            detached.
    """

    surrogate: torch.Tensor
    log_likelihood: torch.Tensor


def mean_covariance(factor: torch.Tensor) -> torch.Tensor:
    """The targets' mean covariance ``(d, d)`` from their precision factors.

    Args:
        factor: full ``(n, d, d)`` or diagonal ``(n, d)`` factors
            (:func:`~snn_policy.gaussian.precision_factor`).

    Returns:
        The mean of the covariances ``P_i^-1``, its diagonal taken as the mean of their
        variances (:func:`~snn_policy.annealing.factor_variances`, the same reduction that
        sets a diagonal model's std).
    """
    full = factor.ndim == 3
    variances = factor_variances(factor, full).mean(dim=0)
    if not full:
        return torch.diag(variances)
    covariance = torch.cholesky_inverse(factor).mean(dim=0)
    covariance.diagonal().copy_(variances)
    return covariance


class Trainer(ABC, Generic[ViewT, DataT]):
    """The generalized-EM trainer's shared logic: settings, ``fit``, ``evaluate``.

    ``fit`` checks its arguments, prepares the data, seeds one generator, builds the optimizer
    and runs the epoch loop (:func:`run_epochs`). A subclass says how: its view of a model
    (:meth:`_view`), its data (:meth:`_data`), one epoch of E- and M-steps (:meth:`_epoch`)
    and the held-out log-likelihood (:meth:`_mean_log_likelihood`). See
    :class:`~snn_policy.EMTrainer` (one data point at a time) and
    :class:`~snn_policy.SMCEMTrainer` (whole sequences) for the settings' meaning.

    These defaults make a model with Bernoulli units find the modes of one-to-many data by
    itself (``docs/em.md`` has the measurements):

    - ``init_output``: before training, the output layer starts from the targets (bias at
      their mean, learned log std at their std, the weights from last-layer Bernoulli units
      to the output drawn with the targets' std, so that the configurations start spread over
      the data rather than on top of each other);
    - ``fan_out_std``: with ``init_output``, the weights from Bernoulli units into the next
      hidden layer are drawn from N(0, fan_out_std^2), so that the next layer responds to
      the configurations non-additively (`~snn_policy.SNN.initialize_bernoulli_fan_out`;
      None keeps PyTorch's initialization);
    - ``annealing``: deterministic annealing of the likelihood's scale over the first epochs
      (:mod:`snn_policy.annealing`); when it ends, a learned output std is set to its
      maximum-likelihood value given the configurations found (exact while a predicted
      std's head and a full covariance's factor are zero, as ``init_output`` starts them and
      the annealing, which replaces the model's covariance, leaves them), and so is one
      factor on the targets' precisions, used from then on (``TrainingHistory.precision_scale``);
    - ``lr_schedule="cosine"``: ``lr`` through the annealing, then a cosine decay towards 0
      (over every epoch without annealing; :func:`learning_rate_scheduler`), so that training
      ends at rest in the optimum the annealing found; ``"constant"`` keeps ``lr``;
    - with ``target_precisions``, the model's own std (learned or predicted) is not in the
      objective; after training it is set from the targets' mean covariance, the same for
      every input and configuration (the square roots of its diagonal, or for a full
      covariance its Cholesky factor: `set_output_covariance`), so that sampling the trained
      model draws noise of the demonstrations' size.

    The first three are for training from scratch: to fine-tune a trained model (e.g. a
    recurrent SNN started from a trained SNN), pass ``init_output=False, annealing=None``, or
    its output layer and the modes it found are reset (and consider ``lr_schedule=
    "constant"``: without annealing, the cosine decays from the first epoch).
    """

    #: the progress bar's label
    label = "EM"

    def __init__(
        self,
        n_samples: int,
        lr: float,
        weight_decay: float,
        batch_size: int,
        exact: bool,
        seed: int | None,
        device: torch.device | str,
        max_grad_norm: float | None,
        validation_samples: int | None,
        annealing: OutputAnnealing | None,
        init_output: bool,
        lr_schedule: str,
        fan_out_std: float | None,
    ) -> None:
        self.n_samples = check_positive_int(n_samples, "n_samples")
        check_optimizer_settings(lr, weight_decay, max_grad_norm)
        self.lr = float(lr)
        self.weight_decay = float(weight_decay)
        self.batch_size = check_positive_int(batch_size, "batch_size")
        self.exact = bool(exact)
        self.seed = seed
        self.device = torch.device(device)
        self.max_grad_norm = max_grad_norm
        self.validation_samples = (
            None
            if validation_samples is None
            else check_positive_int(validation_samples, "validation_samples")
        )
        if annealing is not None and not isinstance(annealing, OutputAnnealing):
            raise TypeError(f"annealing must be an OutputAnnealing or None, got {annealing!r}")
        self.annealing = annealing
        self.init_output = bool(init_output)
        self.lr_schedule = check_lr_schedule(lr_schedule)
        self.fan_out_std = check_fan_out_std(fan_out_std)

    def fit(
        self,
        model: nn.Module,
        inputs: Any,
        targets: Any,
        target_precisions: Any | None = None,
        epochs: int = 15,
        validation: tuple[Any, ...] | None = None,
        progress: bool = True,
        early_stopping: int | None = None,
        normalize_inputs: bool = False,
        callback: Callable[[int, TrainingHistory], None] | None = None,
    ) -> TrainingHistory:
        """Train ``model`` in place.

        Args:
            model: what the trainer trains (see the subclass).
            inputs: the inputs or observations (points or sequences, see the subclass).
            targets: the targets or actions, in the same layout.
            target_precisions: per-sample (or per-step) precisions replacing the model's
                output std in the likelihood: ``(..., d, d)`` symmetric positive definite
                (e.g. the inverse iLQG control covariances) or ``(..., d)`` diagonal. The
                model's own learned std is then not in the objective; after training it is
                set from these covariances (see the class docs).
            epochs: passes over the data.
            validation: ``(inputs, targets)`` or ``(inputs, targets, target_precisions)``
                held out; its mean log-likelihood is recorded after each epoch (it is also
                evaluated once before the first, so that a set that cannot be evaluated fails
                before any work).
            progress: show a progress bar.
            early_stopping: patience in epochs: stop when the validation log-likelihood has
                not improved for this many epochs; the model ends with its best-validation
                weights.
            normalize_inputs: first set the model's input normalization to the mean and std
                of ``inputs`` (policies: needs a ``NormalizedFlattenExtractor``).
            callback: called as ``callback(epoch, history)`` after each epoch (1-based),
                e.g. to checkpoint the model.

        Returns:
            The :class:`TrainingHistory` (nats per data point).

        Raises:
            FloatingPointError: an epoch diverged (a non-finite loss, weights or training
                likelihood) or collapsed the fit (`collapsed`: the log-likelihood of a fixed
                batch of training points fell by far more than an EM step can lower it, and
                did not climb back within `COLLAPSE_EPOCHS` epochs or by the end); the
                model keeps its weights from before that epoch.
        """
        view = self._view(model)
        epochs = check_positive_int(epochs, "epochs")
        check_early_stopping(early_stopping, validation)
        model.to(self.device)
        data = self._data(view, inputs, targets, target_precisions)
        val = self._validation_data(view, validation)
        if normalize_inputs:
            self._normalize_inputs(view, data)
        seed = self._run_seed()
        generator = torch.Generator(device=self.device).manual_seed(seed)
        target_std = self._initialize_output(view, data, seed)
        optimizer = decoupled_adamw(self._parameters(view, model), self.lr, self.weight_decay)
        validate = self._validator(view, model, val, seed)
        scales = self._annealing_scales(view, epochs, target_std)
        annealed = sum(scale is not None for scale in scales)
        scheduler = learning_rate_scheduler(optimizer, self.lr_schedule, epochs, annealed)
        history = TrainingHistory(seed=seed, annealed_epochs=annealed)
        released, held = [data], HeldFit()  # the data with the fitted precision scale

        def train_epoch(epoch: int) -> tuple[float, float]:
            history.learning_rate.append(optimizer.param_groups[0]["lr"])
            epoch_data = self._epoch_data(view, data, released, scales, epoch, history,
                                          generator)
            self._hold(view, model, held, epoch_data, seed)  # before the epoch, its likelihood
            result = self._epoch(view, optimizer, epoch_data, generator)
            scheduler.step()
            return result

        run_epochs(model, epochs, train_epoch, validate, history, progress,
                   f"{self.label} {type(model).__name__}", early_stopping, callback,
                   partial(self._diagnose, view, model, seed, held))
        self._set_output_covariance(view, data, released[0])
        return history

    def _normalize_inputs(self, view: ViewT, data: DataT) -> None:
        """Set the model's input normalization to the mean and std of the data's inputs."""
        flat = self._flat_inputs(data)
        view.set_input_normalization(flat.mean(dim=0), flat.std(dim=0, unbiased=False))

    def _validator(self, view: ViewT, model: nn.Module, val: DataT | None, seed: int
                   ) -> Callable[[], float] | None:
        """The held-out mean log-likelihood as a function of nothing, or None without ``val``.

        It is evaluated once here, so that a validation set that cannot be evaluated fails
        before any work.
        """
        if val is None:
            return None
        validate = partial(self._mean_log_likelihood, view, model, val, seed)
        validate()
        return validate

    def _set_output_covariance(self, view: ViewT, data: DataT, released: DataT) -> None:
        """With target precisions, set the model's output covariance to their mean (``(d, d)``).

        ``released`` is the data as the last epoch trained on it (with the fitted scale).
        """
        if data.factor is not None:
            with torch.no_grad():
                view.set_output_covariance(mean_covariance(self._flat_factor(released)))

    def _validation_data(self, view: ViewT, validation: tuple[Any, ...] | None
                         ) -> DataT | None:
        """``fit``'s validation tuple as validated data, or None without one.

        Raises:
            ValueError: ``validation`` is not ``(inputs, targets)`` or
                ``(inputs, targets, precisions)``.
        """
        if validation is None:
            return None
        if not isinstance(validation, (tuple, list)) or len(validation) not in (2, 3):
            raise ValueError(
                "validation must be (inputs, targets) or (inputs, targets, precisions)"
            )
        return self._data(view, validation[0], validation[1],
                          validation[2] if len(validation) == 3 else None, "validation ")

    def _run_seed(self) -> int:
        """The run's seed: the trainer's, or one drawn from torch's global generator."""
        if self.seed is None:
            return int(torch.randint(0, 2**62, ()).item())
        return self.seed

    def _initialize_output(self, view: ViewT, data: DataT, seed: int) -> torch.Tensor:
        """With ``init_output``, start the output layer (and fan-out) from the targets.

        The draws come from a generator of their own, seeded ``seed + 1``.

        Returns:
            The targets' std per dimension ``(d,)``, clamped to at least 1e-12 (target units).
        """
        targets_seen = self._flat_targets(data)
        target_std = targets_seen.std(dim=0, unbiased=False).clamp_min(1e-12)
        if self.init_output:
            init_generator = torch.Generator(device=self.device).manual_seed(seed + 1)
            view.initialize_output(targets_seen.mean(dim=0), target_std, init_generator)
            if self.fan_out_std is not None:
                view.initialize_bernoulli_fan_out(init_generator, self.fan_out_std)
        return target_std

    def _annealing_scales(self, view: ViewT, epochs: int, target_std: torch.Tensor
                          ) -> list[torch.Tensor | None]:
        """The annealed likelihood scale ``(d,)`` of each epoch, None once it has ended.

        All None without annealing or for a model with one hidden configuration.
        """
        annealing = self.annealing if view.stochastic else None
        if annealing is None:
            return [None] * epochs
        return [annealing.scale(e, epochs, target_std) for e in range(1, epochs + 1)]

    def _epoch_data(self, view: ViewT, data: DataT, released: list[DataT],
                    scales: list[torch.Tensor | None], epoch: int, history: TrainingHistory,
                    generator: torch.Generator) -> DataT:
        """The data epoch ``epoch`` (1-based) trains on.

        An annealed epoch's data has its precision factors broadened by the epoch's scale.
        The first epoch after the annealing ends it (:meth:`_release`), records the fitted
        precision scale in ``history`` and stores in ``released[0]`` the data with that scale,
        which it and every later epoch train on.
        """
        scale = scales[epoch - 1]
        previous = scales[epoch - 2] if epoch > 1 else None
        if scale is None and previous is not None:
            history.precision_scale = self._release(view, data, previous, generator)
            if data.factor is not None:
                released[0] = self._with_factor(
                    data, data.factor * math.sqrt(history.precision_scale))
        if scale is None:
            return released[0]
        factor = annealed_factor(data.factor, scale, self._targets(data).shape)
        return self._with_factor(data, factor)

    def evaluate(
        self,
        model: nn.Module,
        inputs: Any,
        targets: Any,
        target_precisions: Any | None = None,
    ) -> float:
        """Mean log p(y|x) per data point (nats), exact or with ``validation_samples``.

        Args:
            model: the model, as :meth:`fit` takes it.
            inputs: held-out inputs, as :meth:`fit` takes them.
            targets: held-out targets.
            target_precisions: their precisions, or None.
        """
        view = self._view(model)
        data = self._data(view, inputs, targets, target_precisions)
        seed = 0 if self.seed is None else self.seed
        return self._mean_log_likelihood(view, model, data, seed)

    def objective(
        self,
        model: nn.Module,
        inputs: Any,
        targets: Any,
        target_precisions: Any | None = None,
        generator: torch.Generator | None = None,
    ) -> BatchObjective:
        """The EM surrogate and log-likelihood of one batch, as :meth:`fit` uses them.

        Per data point for :class:`~snn_policy.EMTrainer`, per whole sequence for
        :class:`~snn_policy.SMCEMTrainer` (nats).

        Args:
            model: the model, as :meth:`fit` takes it.
            inputs: a batch of inputs, as :meth:`fit` takes them.
            targets: its targets.
            target_precisions: its precisions, or None.
            generator: source of the hidden-unit samples (or particle draws).

        Returns:
            The surrogate ``(B,)`` (differentiable, weights held constant) and the
            log-likelihood ``(B,)`` (exact or estimated, detached).
        """
        view = self._view(model)
        return self._objective(view, self._data(view, inputs, targets, target_precisions),
                               generator)

    def _hold(self, view: ViewT, model: nn.Module, held: HeldFit, data: DataT,
              seed: int) -> None:
        """Record in ``held`` the fit before an epoch that trains on ``data``.

        Its check batch is `_collapse_rows` points (or sequences) spread over ``data``, with
        ``data``'s likelihood (an annealed epoch's is broader). The last check's value is
        reused when the likelihood and the state are those it was measured with. After a
        fall, the batch and its likelihood stay those of the epoch that fell, until the fit
        climbs back (see `_diagnose`).
        """
        if held.falls:
            return
        same = (held.data is data and held.after is not None and held.state is not None
                and equal_states(model.state_dict(), held.state))
        if same:
            assert held.after is not None
            held.before = held.after
        else:
            held.data, held.batch = data, self._spread(data, self._collapse_rows())
            held.before = self._batch_log_likelihood(view, held.batch, seed)
        held.after, held.state = None, None

    def _diagnose(self, view: ViewT, model: nn.Module, seed: int, held: HeldFit
                  ) -> Fault | None:
        """What is wrong with the model after an epoch, or None.

        Checks that every weight is finite, that the log-likelihood of the epoch's check batch
        (``held``: the same points and draws as before the epoch) is finite, and that the
        fit did not fall (`collapsed`): a too large step can leave finite weights at which
        the data is impossible, or merely very unlikely. A fall is a recoverable fault: after
        it, each epoch is checked on the batch of the epoch that fell, until the fit has
        climbed back (`climbed_back`: a transient dip does; a step that threw the weights far
        away leaves the fit where it fell, its units saturated) or the fall has lasted
        `COLLAPSE_EPOCHS` epochs.
        """
        for name, parameter in model.named_parameters():
            if not bool(torch.isfinite(parameter).all()):
                return Fault(f"non-finite weights in {name}")
        assert held.batch is not None, "the epoch's check batch is recorded before it (_hold)"
        after = self._batch_log_likelihood(view, held.batch, seed)
        if not math.isfinite(after):
            return Fault("the log-likelihood of the training data is no longer finite")
        if held.falls:  # ``after`` is on the batch and likelihood of the epoch that fell
            if not climbed_back(held.before, held.fell_to, after):
                held.falls += 1
                return Fault(f"it was still at {after:.4g}",
                             recoverable=held.falls < COLLAPSE_EPOCHS)
            held.falls = 0
        elif math.isfinite(held.before) and collapsed(held.before, after):
            held.falls, held.fell_to = 1, after
            return Fault(f"the log-likelihood of a fixed batch of training points fell from "
                         f"{held.before:.4g} to {after:.4g} nats per point in one epoch",
                         recoverable=True)
        held.after, held.state = after, state_copy(model)
        return None

    def _batch_log_likelihood(self, view: ViewT, batch: DataT, seed: int) -> float:
        """Mean log-likelihood of ``batch`` (nats per data point), the same draws every call."""
        generator = torch.Generator(device=self.device).manual_seed(seed + 2)
        with torch.no_grad():
            total = float(self._objective(view, batch, generator).log_likelihood.sum())
        return total / self._n_points(batch)

    @abstractmethod
    def _n_points(self, data: DataT) -> int:
        """How many data points ``data`` holds (points, or steps of its sequences)."""

    @abstractmethod
    def _spread(self, data: DataT, n: int) -> DataT:
        """``n`` data points (or sequences) of ``data`` spread evenly over it, all if fewer."""

    def _collapse_rows(self) -> int:
        """How many data points (or sequences) the collapse check evaluates each epoch."""
        return COLLAPSE_POINTS

    @abstractmethod
    def _objective(self, view: ViewT, data: DataT, generator: torch.Generator | None
                   ) -> BatchObjective:
        """The surrogate and log-likelihood of validated data (see :meth:`objective`)."""

    @abstractmethod
    def _view(self, model: nn.Module) -> ViewT:
        """The trainer's view of ``model``; raises ``TypeError`` for a model it cannot train."""

    @abstractmethod
    def _data(
        self, view: ViewT, inputs: Any, targets: Any, target_precisions: Any | None = None,
        prefix: str = "",
    ) -> DataT:
        """Validated tensors on the model's device and dtype (``prefix`` names them in errors)."""

    @abstractmethod
    def _flat_inputs(self, data: DataT) -> torch.Tensor:
        """Every real input row of the data, flattened, ``(n, prod(input_shape))``."""

    @abstractmethod
    def _targets(self, data: DataT) -> torch.Tensor:
        """The data's targets as stored (padded for sequences), ``(..., d)``."""

    @abstractmethod
    def _flat_targets(self, data: DataT) -> torch.Tensor:
        """Every real target row, ``(n, d)``."""

    @abstractmethod
    def _flat_factor(self, data: DataT) -> torch.Tensor:
        """The precision factor of every real target row, ``(n, d, d)`` or ``(n, d)``."""

    @abstractmethod
    def _with_factor(self, data: DataT, factor: torch.Tensor) -> DataT:
        """The data with its precision factors replaced (the annealed likelihood)."""

    def _release(self, view: ViewT, data: DataT, scale: torch.Tensor,
                 generator: torch.Generator) -> float:
        """End the annealing: a learned output std starts from the last scale.

        Returns:
            The factor on the targets' precisions for the epochs that follow (1 here).

        Args:
            view: the trainer's view of the model.
            data: the training data (its own precision factors).
            scale: the last annealed scale s(t), ``(d,)``.
            generator: the run's generator.
        """
        log_std = view.learned_log_std()
        if log_std is not None:
            with torch.no_grad():
                log_std.copy_(torch.log(scale))
        return 1.0

    @abstractmethod
    def _parameters(self, view: ViewT, model: nn.Module) -> Iterable[nn.Parameter]:
        """The parameters the M-step updates."""

    @abstractmethod
    def _epoch(
        self, view: ViewT, optimizer: torch.optim.Optimizer, data: DataT,
        generator: torch.Generator,
    ) -> tuple[float, float]:
        """One pass of E- and M-steps; returns the mean surrogate and mean log-likelihood."""

    @abstractmethod
    def _mean_log_likelihood(self, view: ViewT, model: nn.Module, data: DataT, seed: int
                             ) -> float:
        """Held-out mean log-likelihood, with the same random numbers at every call."""


def check_early_stopping(early_stopping: int | None, validation: tuple[Any, ...] | None
                         ) -> None:
    """Raise ``ValueError`` unless ``early_stopping`` is None or a positive int with validation."""
    if early_stopping is not None:
        check_positive_int(early_stopping, "early_stopping")
        if validation is None:
            raise ValueError("early_stopping needs validation data")
