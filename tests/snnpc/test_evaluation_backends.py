"""`run_rollouts` on the analytic twin against PyBullet, and its backend argument."""

import numpy as np
import pytest

from snnpc.evaluation import run_rollouts

ENV_KWARGS = {"obs_mode": "laser", "action_mode": "velocity"}


class SteeringActor:
    """Flies on at 1.8 m/s and steers towards the side where the laser sees farther.

    The lateral set point is smooth in the readings (the difference of the two halves' mean
    normalized distances), so that the two simulators' small laser differences move the
    actions little.
    """

    def reset(self, episode_ids):
        pass

    def act(self, observations, active):
        half = observations.shape[1] // 2  # beams from the right (-pi/2) to the left (pi/2)
        right, left = observations[:, :half].mean(axis=1), observations[:, half:].mean(axis=1)
        actions = np.zeros((len(observations), 4))
        actions[:, 0] = 0.6
        actions[:, 1] = np.clip(left - right, -1.0, 1.0)
        return actions


def start(y, vx=0.0, vy=0.0):
    state = np.zeros(12)
    state[[1, 2, 6, 7]] = [y, 1.5, vx, vy]
    return state


def test_the_analytic_backend_flies_as_pybullet_does():
    states = np.stack([start(0.3), start(-0.3), start(0.45, vy=-0.2), start(-0.25, vx=0.4)])
    pybullet = run_rollouts(SteeringActor(), states, ENV_KWARGS)
    analytic = run_rollouts(SteeringActor(), states, ENV_KWARGS, backend="analytic")
    assert [r.side for r in pybullet] == ["left", "right", "left", "right"]
    for a, b in zip(pybullet, analytic, strict=True):
        assert (b.condition, b.success, b.crash_reason, b.side, b.steps, b.oscillation) == (
            a.condition, a.success, a.crash_reason, a.side, a.steps, a.oscillation)
        # Measured: 6 mm apart at most over the ~130 steps. Two sources, both fed back by the
        # actor: the model's integrator (Euler-angle rates against Bullet's exponential map;
        # the velocity loop turns its angle drift into about 2 mm over 100 steps, see
        # docs/analytic_twin.md) and PyBullet's ray test, which hits up to 1 mm outside a
        # cylinder, so a beam that grazes it reads a hit there and the range in the twin.
        # 2 cm: 3x the measured gap, 4% of the cylinder's radius.
        np.testing.assert_allclose(b.positions, a.positions, rtol=0, atol=0.02)


def test_an_unknown_backend_is_refused():
    with pytest.raises(ValueError, match="unknown backend 'mujoco'"):
        run_rollouts(SteeringActor(), np.stack([start(0.3)]), ENV_KWARGS, backend="mujoco")
