"""Rollout evaluation and Table-1 metrics."""

import math

import numpy as np
import pytest

from quadrotor_gym import QuadrotorDynamics
from snnpc.evaluation import (
    PolicyRollout,
    count_sign_changes,
    run_rollouts,
    side_entropy,
    summarize,
    wilson_interval,
)


class ConstantActor:
    """Hover thrust for everyone; records which rows were asked for."""

    def __init__(self):
        self.hover = QuadrotorDynamics().hover_action
        self.resets = []

    def reset(self, episode_ids):
        self.resets.append(list(episode_ids))

    def act(self, observations, active):
        return np.tile(self.hover, (len(observations), 1))


def start(y, vx=2.0, vy=0.0):
    x0 = np.zeros(12)
    x0[[1, 2, 6, 7]] = [y, 1.5, vx, vy]
    return x0


def test_run_rollouts_outcomes_match_the_geometry():
    actor = ConstantActor()
    rollouts = run_rollouts(actor, np.stack([start(1.5), start(-1.5), start(0.0)]),
                            episode_ids=[7, 8, 9])
    assert actor.resets == [[7, 8, 9]]
    assert [r.condition for r in rollouts] == [7, 8, 9]
    left, right, crash = rollouts
    assert left.success and left.side == "left"
    assert left.time_to_goal == pytest.approx(3.5, abs=0.05)
    assert right.success and right.side == "right"
    assert not crash.success and crash.crash_reason == "obstacle" and crash.time_to_goal is None
    assert crash.steps < left.steps
    assert left.positions.shape == (left.steps + 1, 3)
    assert left.oscillation == 0


def test_groups_of_the_env_pool_give_the_same_rollouts():
    states = np.stack([start(1.5), start(-1.5), start(0.0), start(0.5, vy=0.3), start(-0.2)])
    whole = run_rollouts(ConstantActor(), states, max_steps=40)
    pooled = run_rollouts(ConstantActor(), states, max_steps=40, batch_size=2)
    assert [r.to_dict() for r in whole] == [r.to_dict() for r in pooled]


def test_run_rollouts_rejects_bad_states():
    with pytest.raises(ValueError, match="initial_states"):
        run_rollouts(ConstantActor(), np.zeros((2, 11)))


def test_count_sign_changes():
    assert count_sign_changes(np.array([0.1, 0.2, -0.1, -0.3, 0.2])) == 2
    assert count_sign_changes(np.array([0.1, 0.01, -0.01, 0.2])) == 0  # deadband
    assert count_sign_changes(np.array([])) == 0


def test_wilson_interval_known_values():
    low, high = wilson_interval(5, 10)
    assert low == pytest.approx(0.2366, abs=1e-4) and high == pytest.approx(0.7634, abs=1e-4)
    assert wilson_interval(0, 20)[0] == 0.0
    assert all(math.isnan(v) for v in wilson_interval(0, 0))


def test_side_entropy():
    assert side_entropy(["left", "right"]) == pytest.approx(1.0)
    assert side_entropy(["left"] * 4) == 0.0
    assert math.copysign(1.0, side_entropy(["right"] * 4)) == 1.0  # +0.0: tables say 0.00
    p = 0.25
    assert side_entropy(["left", "right", "right", "right"]) == pytest.approx(
        -(p * math.log(p) + (1 - p) * math.log(1 - p)) / math.log(2)
    )
    assert math.isnan(side_entropy([]))


def test_summarize_rates_are_fractions_of_all_rollouts():
    def r(success, reason, side, osc=0):
        time = 1.0 if success else None
        return PolicyRollout(0, success, reason, side, 10, time, osc, np.zeros((11, 3)))

    rollouts = [r(True, None, "left", 2), r(True, None, "right"), r(True, None, "left"),
                r(False, "obstacle", None, 4), r(False, None, "left"),
                r(False, "ground", "right")]  # passed the cylinder, then crashed: a crash
    s = summarize(rollouts)
    assert s["n_rollouts"] == 6
    assert s["crash_rate"] == 2 / 6 and s["success_rate"] == 3 / 6
    assert s["timeout_rate"] == pytest.approx(1 / 6)
    assert s["left_rate"] == 3 / 6 and s["right_rate"] == 1 / 6
    assert s["crash_rate"] + s["left_rate"] + s["right_rate"] <= 1
    assert s["side_entropy"] == pytest.approx(side_entropy(["left", "right", "left"]))
    assert s["oscillation"] == pytest.approx(6 / 6)
    assert s["crash_reasons"] == {"obstacle": 1, "ground": 1}
    low, high = s["side_entropy_ci"]
    assert 0 <= low <= s["side_entropy"] <= high <= 1
    with pytest.raises(ValueError):
        summarize([])


def test_a_rendered_rollout_is_an_animated_gif(tmp_path):
    from PIL import Image

    from snnpc.video import render_rollout, write_gif

    gif, info = render_rollout(ConstantActor(), start(0.0, vx=3.0), size=(64, 48),
                               frame_skip=4)
    write_gif(tmp_path / "crash.gif", gif)
    assert info["crash_reason"] == "obstacle"
    with Image.open(tmp_path / "crash.gif") as gif:
        assert gif.size == (64, 48) and gif.n_frames > 3


def test_videos_rendered_on_a_pool_are_those_rendered_here(tmp_path):
    # The same actor, start and draws: the GIF's bytes do not depend on where it was
    # rendered (the same code on the same machine, torch on one thread in both).
    from snnpc import pipeline
    from snnpc.stages import evaluation, training
    from snnpc.workers import process_pool

    settings = pipeline.Settings.quick(methods=("MLP", "SNN"), checkpoints=(3,), max_steps=12)
    seeds = pipeline.Seeds.from_settings(settings)
    built = training.build_models(settings, seed=0)
    models = {name: built[training.method_kind(name)] for name in settings.method_names}
    states = evaluation.test_conditions(settings, seeds)
    evaluation.record_videos(settings, tmp_path / "here", models, states, seeds, progress=False)
    with process_pool(2) as pool:
        evaluation.record_videos(settings, tmp_path / "pool", models, states, seeds,
                                 progress=False, executor=pool)
    for name in settings.method_names:
        here = (tmp_path / "here" / "videos" / f"{name}.gif").read_bytes()
        assert (tmp_path / "pool" / "videos" / f"{name}.gif").read_bytes() == here, name
    # A GIF already there is kept, not rendered again.
    kept = tmp_path / "pool" / "videos" / "MLP.gif"
    kept.write_bytes(b"GIF89a")
    evaluation.record_videos(settings, tmp_path / "pool", models, states, seeds, progress=False)
    assert kept.read_bytes() == b"GIF89a"
