"""Hybrid stochastic neural network (SNN) policies trained by generalized EM.

Feed-forward networks with Bernoulli hidden units (:class:`SNN`), a mixture-density baseline
(:class:`MDN`), the generalized-EM trainer (:class:`EMTrainer`) and a Stable-Baselines3 policy
(:class:`SNNPolicy`) whose actor is an SNN; their recurrent extension (:class:`RecurrentSNN`)
trained by sequential Monte Carlo EM (:class:`SMCEMTrainer`, the paper's Algorithm 1), with a
stateful SB3 policy (:class:`RecurrentSNNPolicy`). Depends on torch and Stable-Baselines3 only.
"""

from snn_policy.adapters import EMModel, PolicyAdapter, as_em_model
from snn_policy.components import Components
from snn_policy.distribution import SNNDistribution
from snn_policy.em import BatchObjective, EMTrainer, TrainingHistory
from snn_policy.gaussian import gaussian_log_prob, precision_factor
from snn_policy.layers import HybridLayer
from snn_policy.mdn import MDN
from snn_policy.mixture import ConditionalGaussianMixture
from snn_policy.normalization import InputNormalizer, NormalizedFlattenExtractor
from snn_policy.policy import SNNPolicy
from snn_policy.recurrent import RecurrentSNN, RecurrentStep
from snn_policy.recurrent_policy import RecurrentSNNPolicy
from snn_policy.smc import ParticleCarry, ParticleFilterResult
from snn_policy.smc_em import SMCEMTrainer
from snn_policy.snn import SNN

__all__ = [
    "MDN",
    "SNN",
    "BatchObjective",
    "Components",
    "ConditionalGaussianMixture",
    "EMModel",
    "EMTrainer",
    "HybridLayer",
    "InputNormalizer",
    "NormalizedFlattenExtractor",
    "ParticleCarry",
    "ParticleFilterResult",
    "PolicyAdapter",
    "RecurrentSNN",
    "RecurrentSNNPolicy",
    "RecurrentStep",
    "SMCEMTrainer",
    "SNNDistribution",
    "SNNPolicy",
    "TrainingHistory",
    "as_em_model",
    "gaussian_log_prob",
    "precision_factor",
]
