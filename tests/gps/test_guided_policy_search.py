"""The GPS loop's order of calls, and starting it from a policy trained before."""

import numpy as np
import pytest

import gps


def dataset(iteration: int) -> gps.DemoDataset:
    """One trajectory whose actions carry the iteration that made them."""
    return gps.DemoDataset(observations=[np.zeros((2, 1))], actions=[np.full((2, 1), iteration)],
                           action_means=[np.full((2, 1), iteration)],
                           action_covariances=[np.ones((2, 1, 1))], states=[np.zeros((3, 1))],
                           condition_ids=[0], success=[True])


class Phase:
    """Records each call; a policy-aware phase."""

    policy_aware = True

    def __init__(self) -> None:
        self.calls: list[tuple[int, object]] = []

    def __call__(self, iteration: int, policy: object) -> gps.PhaseOutput:
        self.calls.append((iteration, policy))
        return gps.PhaseOutput(dataset(iteration), {"iteration": iteration})


def fit(data: gps.DemoDataset) -> str:
    return f"policy of iteration {int(data.actions[0][0, 0])}"


def test_each_iteration_hands_its_policy_to_the_next_phase():
    phase = Phase()
    result = gps.GuidedPolicySearch(fit, phase, n_iterations=3).run()
    assert phase.calls == [(0, None), (1, "policy of iteration 0"), (2, "policy of iteration 1")]
    assert result.policies == ("policy of iteration 0", "policy of iteration 1",
                               "policy of iteration 2")
    assert [r["iteration"] for r in result.records] == [0, 1, 2]


def test_a_search_starts_later_from_a_policy_trained_before():
    phase = Phase()
    result = gps.GuidedPolicySearch(fit, phase, n_iterations=3).run("trained", first_iteration=1)
    assert phase.calls == [(1, "trained"), (2, "policy of iteration 1")]
    assert result.policy == "policy of iteration 2" and len(result.datasets) == 2


@pytest.mark.parametrize(("policy", "first", "message"), [
    (None, 1, "first_iteration=1 needs the policy of the iteration before"),
    ("trained", 3, r"first_iteration must be an integer in \[0, n_iterations = 3\), got 3"),
    ("trained", -1, "got -1"), ("trained", 1.0, "got 1.0"), ("trained", True, "got True"),
])
def test_a_start_outside_the_iterations_is_refused(policy, first, message):
    search = gps.GuidedPolicySearch(fit, Phase(), n_iterations=3)
    with pytest.raises(ValueError, match=message):
        search.run(policy, first_iteration=first)
