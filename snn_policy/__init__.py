"""Hybrid stochastic neural network (SNN) policies trained by generalized EM.

Feed-forward networks with Bernoulli hidden units (:class:`SNN`), a mixture-density baseline
(:class:`MDN`), the generalized-EM trainer (:class:`EMTrainer`) and a Stable-Baselines3 policy
(:class:`SNNPolicy`) whose actor is an SNN; their recurrent extension (:class:`RecurrentSNN`)
trained by sequential Monte Carlo EM (:class:`SMCEMTrainer`, the paper's Algorithm 1), with a
stateful SB3 policy (:class:`RecurrentSNNPolicy`). Today's multi-modal peers: a diffusion
policy (:class:`DiffusionModel`), flow matching (:class:`FlowModel`), both trained by
:class:`GenerativeTrainer` and acting through :class:`GenerativePolicy`, and an MDN whose size
and learning rate are tuned by held-out likelihood (:func:`tune_mdn`). Depends on torch and
Stable-Baselines3 only; the diffusion model also needs diffusers (the ``peers`` extra), imported
when one is built.
"""

from snn_policy.callbacks import HeldDrawsPerEpisode
from snn_policy.diffusion import DiffusionModel
from snn_policy.distribution import SNNDistribution
from snn_policy.em import EMTrainer
from snn_policy.epochs import TrainingHistory
from snn_policy.flow import FlowModel
from snn_policy.generative_policy import GenerativePolicy
from snn_policy.generative_training import GenerativeHistory, GenerativeTrainer
from snn_policy.mdn import MDN
from snn_policy.mixture import ConditionalGaussianMixture
from snn_policy.model_selection import MDNSelection, tune_mdn
from snn_policy.normalization import NormalizedFlattenExtractor
from snn_policy.policy import SNNPolicy, actor_latent
from snn_policy.recurrent import RecurrentSNN
from snn_policy.recurrent_policy import RecurrentSNNPolicy
from snn_policy.smc_em import SMCEMTrainer
from snn_policy.snn import SNN

__all__ = [
    "MDN",
    "SNN",
    "ConditionalGaussianMixture",
    "DiffusionModel",
    "EMTrainer",
    "FlowModel",
    "GenerativeHistory",
    "GenerativePolicy",
    "GenerativeTrainer",
    "HeldDrawsPerEpisode",
    "MDNSelection",
    "NormalizedFlattenExtractor",
    "RecurrentSNN",
    "RecurrentSNNPolicy",
    "SMCEMTrainer",
    "SNNDistribution",
    "SNNPolicy",
    "TrainingHistory",
    "actor_latent",
    "tune_mdn",
]
