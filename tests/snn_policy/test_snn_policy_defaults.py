"""`SNNPolicy` with every default, trained by `EMTrainer()` with every default, on data whose
number of modes changes with the input: what an SB3 user gets without choosing a layout
(issue #30; the layout was chosen on `benchmarks/snn_defaults.py`'s selection suite, and this
data's parameters are none of that suite's)."""

import numpy as np
import pytest
import torch
from gymnasium import spaces
from stable_baselines3.common.utils import ConstantSchedule

from snn_policy import EMTrainer, SNNPolicy

NOISE, HALF_GAP, SPLIT = 0.03, 0.6, 0.2


def branching(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """One mode (0) for x <= SPLIT, two at +-HALF_GAP beyond it (an obstacle ahead)."""
    x = rng.uniform(-1.0, 1.0, (n, 1))
    side = np.where(rng.random((n, 1)) < 0.5, -1.0, 1.0)
    y = np.where(x > SPLIT, side * HALF_GAP, 0.0) + NOISE * rng.standard_normal((n, 1))
    return x.astype(np.float32), y.astype(np.float32)


@pytest.mark.parametrize("seed", [0, 1])
def test_default_policy_samples_on_the_branches(seed):
    rng = np.random.default_rng(seed)
    x, y = branching(2000, rng)
    box = spaces.Box(-1.0, 1.0, (1,), np.float32)
    torch.manual_seed(seed)
    policy = SNNPolicy(box, box, ConstantSchedule(3e-4))
    EMTrainer(seed=seed).fit(policy, x, y, epochs=100, progress=False)
    xt, _ = branching(4000, np.random.default_rng(10_000 + seed))
    torch.manual_seed(seed)
    actions, _ = policy.predict(xt, deterministic=False)
    branches = np.where(xt > SPLIT, HALF_GAP, 0.0)
    distance = np.minimum(np.abs(actions - branches), np.abs(actions + branches))
    off = distance > 4 * NOISE  # farther than 4 noise stds from every branch
    # The criterion: under 5% of samples off every mode (the old default: 57-61%).
    assert off.mean() < 0.05
    # Both branches are taken, near half each (0.15: the suite's share tolerance).
    upper = actions[(xt > SPLIT) & ~off] > 0
    assert abs(upper.mean() - 0.5) <= 0.15
