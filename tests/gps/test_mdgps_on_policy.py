"""On-policy MDGPS (``sampling="policy"``) on the linear-quadratic system of test_mdgps.py, against
the discrete algebraic Riccati equation; several controllers per condition (modes), a controller
without samples keeping its own; bad input.

The global policy class (u ~ N(K x + k, S), fitted by least squares) contains the optimum, the
stationary DARE gain, so the loop must converge to it when every iteration samples the policy
itself and trains it on the states it visits, as when it samples the controllers."""

import itertools

import numpy as np
import pytest

import gps
from tests.gps.test_mdgps import (
    COST,
    DT,
    ETA_MIN,
    HORIZON,
    KL_STEP,
    SAMPLES,
    STARTS,
    A,
    B,
    gain_errors,
    initial_controllers,
    least_squares,
    make_sampler,
)

MODEL = gps.LinearDynamics(A, B, DT)


def fly(policy, start, count, rng, process_noise=1e-2):
    """``count`` flights of ``u ~ N(K x + k, S)`` from ``start`` (+ N(0, 0.1^2) per coordinate),
    with N(0, process_noise^2) on each state: ``TrajectorySamples``."""
    X = np.empty((count, HORIZON + 1, 2))
    U = np.empty((count, HORIZON, 1))
    X[:, 0] = start + 0.1 * rng.standard_normal((count, 2))
    chol = np.linalg.cholesky(policy.S)
    for t in range(HORIZON):
        U[:, t] = X[:, t] @ policy.K.T + policy.k + rng.standard_normal((count, 1)) @ chol.T
        X[:, t + 1] = MODEL.step(X[:, t], U[:, t]) + process_noise * rng.standard_normal(
            (count, 2))
    return gps.TrajectorySamples(X, U)


def make_policy_sampler(seed):
    """Flies the policy SAMPLES times from STARTS[condition]; every sample is condition's."""
    rng = np.random.default_rng(seed)

    def sample(condition, policy):
        return fly(policy, STARTS[condition], SAMPLES, rng), np.full(SAMPLES, condition)

    return sample


def on_policy_phase(seed, **kwargs):
    return gps.MDGPSPhase(initial_controllers(), make_sampler(seed, 1e-2, 0.0), COST,
                          kl_step=KL_STEP, dynamics=MODEL, sampling="policy",
                          policy_sampler=make_policy_sampler(seed + 100), **kwargs)


def test_on_policy_mdgps_converges_to_the_lqr_gain_within_each_kl_bound():
    phase = on_policy_phase(0)
    result = gps.GuidedPolicySearch(least_squares, phase, n_iterations=8).run()
    errors = gain_errors(result)
    # Measured (seeds 0-3): 1, 0.19-0.22, 6-8e-4, 5e-8 to 2e-7, 2.5-4e-8, ... 1e-8: as with
    # the controllers' samples (test_mdgps.py), the local model, the cost model and the
    # linearization of a linear policy are exact and the S-step fits linear targets exactly,
    # so only the mirror-descent iteration limits the error; 1e-6 leaves a 5x margin after 3
    # C-steps and fails after 2 (6e-4).
    assert errors[1] > 0.1 and np.all(errors[3:] < 1e-6)
    np.testing.assert_allclose(result.policy.k, 0.0, atol=1e-6)
    records = result.records
    assert records[0].sampling == "controllers" and records[0].c_steps == ()
    for record in records[1:]:
        assert record.sampling == "policy" and record.kept == () and record.unassigned == 0
        np.testing.assert_array_equal(record.sample_counts, [SAMPLES, SAMPLES])
        assert len(record.c_steps) == len(STARTS)  # one per controller, never merged
        for step in record.c_steps:
            assert step.kl_bound == pytest.approx(KL_STEP * record.step_multiplier * HORIZON)
            # the dual search stops within 10 % below the bound, or at the smallest eta
            assert step.kl <= step.kl_bound
            assert step.kl >= 0.9 * step.kl_bound or step.eta == ETA_MIN
    for previous, record in itertools.pairwise(records[1:]):
        assert record.step_multiplier == gps.step_multiplier(
            record.predicted_improvement, record.actual_improvement, previous.step_multiplier)
    costs = np.array([record.costs for record in records])
    assert np.all(costs[-1] < 0.2 * costs[0])


def test_the_s_step_gets_the_policys_states_labelled_by_the_new_controllers():
    phase = on_policy_phase(1)
    first = phase(0, None)
    policy = least_squares(first.dataset)
    output = phase(1, policy)
    data = output.dataset
    assert data.metadata["controllers"] == [0] * SAMPLES + [1] * SAMPLES
    assert data.metadata["samples"] == list(range(SAMPLES)) * 2
    # The targets are the new controllers' means at the states the policy visited, not at
    # the controllers' own samples: the first iteration's states are none of these.
    for i, (states, means) in enumerate(zip(data.states, data.action_means, strict=True)):
        controller = phase.controllers[data.metadata["controllers"][i]]
        np.testing.assert_allclose(means, np.einsum("tmn,tn->tm", controller.K, states[:-1])
                                   + controller.k, rtol=1e-12)
        assert not any(np.array_equal(states, old) for old in first.dataset.states)


class SidedSampler:
    """Condition 0 has two controllers (modes 0 and 1), condition 1 one (2). Each flight of
    condition 0 goes to mode 0 when its start lies above the line x0[0] = 1 and to mode 1
    below, except where ``only_first`` sends all but one to mode 0 and one to no controller
    (-1)."""

    def __init__(self, seed):
        self.rng, self.only_first, self.calls = np.random.default_rng(seed), False, []

    def __call__(self, condition, policy):
        self.calls.append(condition)
        samples = fly(policy, STARTS[condition], SAMPLES, self.rng)
        if condition == 1:
            return samples, np.full(SAMPLES, 2)
        if self.only_first:
            return samples, np.array([-1] + [0] * (SAMPLES - 1))
        return samples, np.where(samples.states[:, 0, 0] >= 1.0, 0, 1)


def sided_phase(sampler):
    controllers = initial_controllers() + initial_controllers()[:1]
    starts = (STARTS[0], STARTS[0], STARTS[1])

    def controller_sampler(index, controller):
        return fly(open_loop(controller), starts[index], SAMPLES, np.random.default_rng(index))

    return gps.MDGPSPhase(controllers, controller_sampler, COST, kl_step=KL_STEP,
                          dynamics=MODEL, sampling="policy", policy_sampler=sampler,
                          conditions=[0, 0, 1])


def open_loop(controller):
    """An open-loop controller of initial_controllers() as a policy to fly."""
    return type("Open", (), {"K": controller.K[0], "k": controller.k[0],
                             "S": controller.covariance[0]})()


def test_each_mode_keeps_its_own_controller_and_one_without_samples_is_kept():
    sampler = SidedSampler(2)
    phase = sided_phase(sampler)
    policy = least_squares(phase(0, None).dataset)
    record = phase(1, policy).record
    assert sampler.calls == [0, 1]  # once per condition, in order
    counts = record.sample_counts
    assert counts[0] > 0 and counts[1] > 0 and counts[0] + counts[1] == SAMPLES
    assert counts[2] == SAMPLES and record.kept == ()
    # Each mode's C-step runs on its own samples alone: redone from the samples the targets
    # hold for it (the same arrays through the same functions, so equal to rounding), from
    # the multiplier the previous C-step left (the dual search's warm start).
    etas = list(phase.etas)
    output = phase(2, policy)
    data = output.dataset
    assert len(output.record.c_steps) == 3
    for index in range(3):
        rows = [i for i, c in enumerate(data.metadata["controllers"]) if c == index]
        X, U = np.stack([data.states[i] for i in rows]), np.stack([data.actions[i] for i in rows])
        means, covariances = policy.prob(X[:, :-1])
        reference = gps.fit_policy_linearization(X[:, :-1], means, covariances, 0.1)
        model = gps.linearize_dynamics(MODEL, X, U)
        if index < 2:  # the modes' starts lie on their own side of x0[0] = 1
            assert (model.x0_mean[0] >= 1.0) == (index == 0)
        step = output.record.c_steps[index]
        redone = gps.c_step(model, gps.local_cost(COST, X, U), reference, step.kl_bound,
                            etas[index])
        np.testing.assert_allclose(phase.controllers[index].K, redone.controller.K,
                                   rtol=1e-9, atol=1e-12)
    policy = least_squares(data)
    before = phase.controllers
    sampler.only_first = True
    output = phase(3, policy)
    record = output.record
    assert record.kept == (1,) and record.c_steps[1] is None and record.unassigned == 1
    assert np.isnan(record.costs[1]) and np.isnan(record.kl[1]) and np.isfinite(record.kl[0])
    np.testing.assert_array_equal(record.sample_counts, [SAMPLES - 1, 0, SAMPLES])
    assert phase.controllers[1] is before[1]  # kept, untouched
    assert phase.controllers[0] is not before[0]
    metadata = output.dataset.metadata
    assert 1 not in metadata["controllers"] and len(output.dataset) == 2 * SAMPLES - 1
    assert metadata["samples"][:SAMPLES - 1] == list(range(1, SAMPLES))  # sample 0: no one's
    np.testing.assert_array_equal(output.dataset.condition_ids,
                                  [0] * (SAMPLES - 1) + [1] * SAMPLES)


def test_the_kl_step_adapts_over_the_controllers_sampled_in_both_iterations():
    sampler = SidedSampler(3)
    phase = sided_phase(sampler)
    policy = least_squares(phase(0, None).dataset)
    for iteration in (1, 2):
        policy = least_squares(phase(iteration, policy).dataset)
    sampler.only_first = True
    before = phase.multiplier
    record = phase(3, policy).record
    # Controller 1 had no samples: the rule runs on controllers 0 and 2 alone.
    assert record.predicted_improvement is not None
    assert record.step_multiplier == gps.step_multiplier(
        record.predicted_improvement, record.actual_improvement, before)


def test_bad_on_policy_input_is_refused_clearly():
    sampler = make_sampler(0, 0.0, 0.0)
    with pytest.raises(ValueError, match="sampling must be one of"):
        gps.MDGPSPhase(initial_controllers(), sampler, COST, kl_step=KL_STEP, sampling="both")
    with pytest.raises(ValueError, match="sampling='policy' needs a policy_sampler"):
        gps.MDGPSPhase(initial_controllers(), sampler, COST, kl_step=KL_STEP,
                       sampling="policy")
    with pytest.raises(ValueError, match="sampler must be callable"):
        gps.MDGPSPhase(initial_controllers(), None, COST, kl_step=KL_STEP)
    with pytest.raises(ValueError, match="conditions must hold one integer >= 0 per controller"):
        gps.MDGPSPhase(initial_controllers(), sampler, COST, kl_step=KL_STEP,
                       conditions=[0])
    no_sampler = gps.MDGPSPhase(initial_controllers(), None, COST, kl_step=KL_STEP,
                                sampling="policy", policy_sampler=make_policy_sampler(0))
    with pytest.raises(ValueError, match="no sampler"):
        no_sampler(0, None)  # iteration 0 has no policy: it samples the controllers
    policy = least_squares(on_policy_phase(0)(0, None).dataset)

    def phase_with(policy_sampler):
        return gps.MDGPSPhase(initial_controllers(), sampler, COST, kl_step=KL_STEP,
                              dynamics=MODEL, sampling="policy", policy_sampler=policy_sampler)

    rng = np.random.default_rng(0)
    with pytest.raises(TypeError, match=r"must return \(gps\.TrajectorySamples, assignment\)"):
        phase_with(lambda condition, policy: fly(policy, STARTS[0], 3, rng))(1, policy)
    with pytest.raises(ValueError, match=r"assignment for condition 0 must hold.*\[0\]"):
        # controller 1 belongs to condition 1: a sample of condition 0 may not go to it
        phase_with(lambda condition, policy: (fly(policy, STARTS[0], 3, rng),
                                              np.array([0, 1, 0])))(1, policy)
    with pytest.raises(ValueError, match="no controller got a sample"):
        phase_with(lambda condition, policy: (fly(policy, STARTS[0], 3, rng),
                                              np.full(3, -1)))(1, policy)
    with pytest.raises(ValueError, match=r"expected at least 1 of \(30, 2, 1\)"):
        short = gps.TrajectorySamples(np.zeros((2, 5, 2)), np.zeros((2, 4, 1)))
        phase_with(lambda condition, policy: (short, np.full(2, condition)))(1, policy)


def test_a_c_step_that_cannot_meet_its_bound_keeps_its_controller_and_says_so():
    # A bound of 1e-300 nats per step: even at eta_max = 1e16 the new controller is farther
    # than that from the policy, so every dual search fails (gps.CStepError); the loop keeps
    # each controller, warns, and records why, instead of stopping.
    phase = gps.MDGPSPhase(initial_controllers(), make_sampler(0, 1e-2, 0.0), COST,
                           kl_step=1e-300, dynamics=MODEL, sampling="policy",
                           policy_sampler=make_policy_sampler(100))
    policy = least_squares(phase(0, None).dataset)
    before = phase.controllers
    with pytest.warns(UserWarning) as caught:
        output = phase(1, policy)
    assert [str(w.message).split(": c_step")[0] for w in caught] == [
        f"MDGPS iteration 1: controller {i} keeps its controller" for i in (0, 1)]
    record = output.record
    assert record.failed == (0, 1) and record.kept == ()
    assert record.c_steps == (None, None)
    assert all("even at eta_max=1e+16" in message for message in record.failures.values())
    assert all(new is old for new, old in zip(phase.controllers, before, strict=True))
    np.testing.assert_array_equal(record.sample_counts, [SAMPLES, SAMPLES])
    assert len(output.dataset) == 2 * SAMPLES  # the samples still carry (the kept) targets
    with pytest.raises(gps.CStepError):  # what c_step itself raises, a ValueError
        gps.c_step(gps.linearize_dynamics(MODEL, output.dataset.states[0][None],
                                          output.dataset.actions[0][None]),
                   gps.local_cost(COST, output.dataset.states[0][None],
                                  output.dataset.actions[0][None]),
                   before[0], 1e-300)
