"""The multi-modal peers (diffusion policy, flow matching, tuned MDN): sanity probes on two
modes, saving and loading, seeded determinism, the SB3 policy, and clear errors."""

import numpy as np
import pytest
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from snn_policy import (
    MDN,
    DiffusionModel,
    FlowModel,
    GenerativePolicy,
    GenerativeTrainer,
    tune_mdn,
)
from snn_policy.generative import sinusoidal_embedding
from snn_policy.model_selection import validation_split
from tests.snn_policy.test_em_modes import mode_statistics, two_modes

pytestmark = pytest.mark.usefixtures("one_torch_thread")

PEERS = {"diffusion": DiffusionModel, "flow": FlowModel}


@pytest.fixture(scope="module")
def trained():
    """A diffusion and a flow model trained on the two modes (once for the module)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    x, y = two_modes(1500, seed=1)
    models = {}
    for name, model_class in PEERS.items():
        torch.manual_seed(1)
        model = model_class(1, 1, hidden_sizes=(64, 64, 64))
        # 3,000 steps of full-size batches: sharp modes (33 noise stds apart) need a sharply
        # learned field; fewer steps leave a bridge of samples between them.
        GenerativeTrainer(lr=3e-3, batch_size=500, seed=1).fit(
            model, x, y, epochs=1000, progress=False, normalize_inputs=True)
        models[name] = model
    torch.set_num_threads(threads)
    return models


def tiny(name: str, input_dim: int = 3, output_dim: int = 2):
    torch.manual_seed(0)
    model = PEERS[name](input_dim, output_dim, hidden_sizes=(8,), n_steps=4)
    model.set_input_normalization(torch.arange(input_dim) * 0.5, torch.full((input_dim,), 2.0))
    model.set_target_range(-torch.ones(output_dim), torch.arange(output_dim) + 1.0)
    return model


@pytest.mark.parametrize("name", sorted(PEERS))
def test_a_peer_samples_both_modes_and_not_between_them(trained, name):
    x_test, _ = two_modes(2000, seed=2)
    samples = trained[name].sample(x_test, 1, generator=torch.Generator().manual_seed(0))
    assert samples.shape == (1, 2000, 1)
    between, right = mode_statistics(samples[0, :, 0].numpy())
    assert between < 0.05
    assert abs(right - 0.5) < 0.15


def test_the_tuned_mdn_picks_by_held_out_likelihood_and_samples_both_modes():
    x, y = two_modes(1500, seed=1)
    selection = tune_mdn(x, y, hidden_sizes=(16, 16), components=(1, 4),
                         learning_rates=(3e-3, 1e-2), epochs=20, seed=1,
                         trainer_kwargs=dict(batch_size=100))
    assert [(s.n_components, s.lr) for s in selection.scores] == [
        (1, 3e-3), (1, 1e-2), (4, 3e-3), (4, 1e-2)]
    best = max(selection.scores, key=lambda s: s.validation_log_likelihood)
    assert (selection.n_components, selection.lr) == (best.n_components, best.lr)
    assert selection.n_components == 4  # one Gaussian is 2 nats worse
    assert isinstance(selection.model, MDN) and selection.model.n_components == 4
    assert selection.validation_rows == 300
    assert len(selection.history.objective) == 20
    assert selection.to_dict()["scores"][0]["n_components"] == 1
    x_test, _ = two_modes(2000, seed=2)
    with torch.no_grad():
        samples = selection.model.sample(x_test, 1, generator=torch.Generator().manual_seed(0))
    between, right = mode_statistics(samples[0, :, 0].numpy())
    assert between < 0.05
    assert abs(right - 0.5) < 0.15


def test_the_validation_split_holds_out_whole_groups():
    groups = np.repeat(np.arange(10), 7)
    fit, held = validation_split(70, 0.2, seed=3, groups=groups)
    assert len(held) == 14 and len(np.unique(groups[held])) == 2
    assert not set(groups[fit]) & set(groups[held])
    assert sorted([*fit, *held]) == list(range(70))
    fit_rows, held_rows = validation_split(70, 0.2, seed=3)
    assert len(held_rows) == 14 and not set(fit_rows) & set(held_rows)
    with pytest.raises(ValueError, match="fraction"):
        validation_split(70, 1.0, seed=3)
    with pytest.raises(ValueError, match="one label per row"):
        validation_split(70, 0.2, seed=3, groups=groups[:5])


@pytest.mark.parametrize("name", sorted(PEERS))
def test_save_and_load_give_identical_seeded_samples(tmp_path, name):
    model = tiny(name)
    inputs = torch.randn(5, 3)
    model.save(tmp_path / "model.pt")
    loaded = PEERS[name].load(tmp_path / "model.pt")
    assert loaded._get_constructor_parameters() == model._get_constructor_parameters()
    before = model.sample(inputs, 4, generator=torch.Generator().manual_seed(7))
    after = loaded.sample(inputs, 4, generator=torch.Generator().manual_seed(7))
    torch.testing.assert_close(before, after, rtol=0, atol=0)
    with pytest.raises(ValueError, match="load it with"):
        MDN.load(tmp_path / "model.pt")


@pytest.mark.parametrize("name", sorted(PEERS))
def test_sampling_is_a_function_of_the_generator_and_the_noise(name):
    model = tiny(name)
    inputs = torch.randn(6, 3)
    first = model.sample(inputs, 3, generator=torch.Generator().manual_seed(1))
    again = model.sample(inputs, 3, generator=torch.Generator().manual_seed(1))
    other = model.sample(inputs, 3, generator=torch.Generator().manual_seed(2))
    torch.testing.assert_close(first, again, rtol=0, atol=0)
    assert not torch.equal(first, other)
    noise = torch.randn((3, 6, 2), generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(model.generate(inputs, noise), first, rtol=0, atol=0)
    # Sample m of input b depends on that input and its noise only.
    torch.testing.assert_close(model.generate(inputs[2:3], noise[1:2, 2:3]), first[1:2, 2:3])
    assert model.sample(inputs, 2, n_steps=1).shape == (2, 6, 2)


@pytest.mark.parametrize("name", sorted(PEERS))
def test_training_is_seeded_and_recorded(name):
    x, y = two_modes(300, seed=4)
    runs = []
    for _ in range(2):
        torch.manual_seed(0)
        model = PEERS[name](1, 1, hidden_sizes=(8,), n_steps=4)
        history = GenerativeTrainer(lr=1e-3, batch_size=64, seed=5).fit(
            model, x, y, epochs=3, validation=(x[:50], y[:50]), progress=False,
            normalize_inputs=True)
        runs.append((model, history))
    (first, history), (second, _) = runs
    assert len(history.loss) == len(history.validation_loss) == 3
    assert history.seed == 5 and history.to_dict()["loss"] == history.loss
    for a, b in zip(first.state_dict().values(), second.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    # The targets' range maps to [-1, 1].
    scale = first.target_normalizer
    torch.testing.assert_close(scale.mean - scale.std, torch.as_tensor(y.min(0)))
    torch.testing.assert_close(scale.mean + scale.std, torch.as_tensor(y.max(0)))
    assert GenerativeTrainer(seed=5, batch_size=64).evaluate(first, x[:50], y[:50]) == (
        pytest.approx(history.validation_loss[-1]))


def test_the_time_embedding_has_sines_then_cosines():
    times = torch.tensor([0.0, 0.25, 1.0])
    features = sinusoidal_embedding(times, 8)
    assert features.shape == (3, 8)
    torch.testing.assert_close(features[0], torch.tensor([0.0] * 4 + [1.0] * 4))
    torch.testing.assert_close(features[:, 0], torch.sin(1000 * times))


@pytest.mark.parametrize("name", sorted(PEERS))
def test_bad_input_is_refused_clearly(name):
    model = tiny(name)
    trainer = GenerativeTrainer(seed=0)
    good_x, good_y = np.zeros((4, 3), np.float32), np.zeros((4, 2), np.float32)
    with pytest.raises(ValueError, match=r"inputs must have shape \(N, 3\)"):
        model.sample(np.zeros((4, 2)), 1)
    with pytest.raises(ValueError, match="targets has 3 rows"):
        trainer.fit(model, good_x, good_y[:3], epochs=1, progress=False)
    bad = good_x.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"inputs contains NaN .* row 2"):
        trainer.fit(model, bad, good_y, epochs=1, progress=False)
    with pytest.raises(ValueError, match="validation targets contains NaN"):
        trainer.fit(model, good_x, good_y, validation=(good_x, np.full_like(good_y, np.inf)),
                    progress=False)
    for steps in (0, -1):
        with pytest.raises(ValueError, match="n_steps must be an integer >= 1"):
            model.sample(good_x, 1, n_steps=steps)
        with pytest.raises(ValueError, match="n_steps must be an integer >= 1"):
            PEERS[name](3, 2, n_steps=steps)
    with pytest.raises(ValueError, match="n must be"):
        model.sample(good_x, 0)
    with pytest.raises(ValueError, match=r"noise must have shape \(n, 4, 2\)"):
        model.generate(good_x, torch.zeros(1, 4, 3))
    with pytest.raises(ValueError, match="noise contains NaN"):
        model.generate(good_x, torch.full((1, 4, 2), torch.inf))
    with pytest.raises(ValueError, match="epochs"):
        trainer.fit(model, good_x, good_y, epochs=0)
    with pytest.raises(ValueError, match="activation"):
        PEERS[name](3, 2, activation="gelu")
    with pytest.raises(TypeError, match="GenerativeTrainer trains"):
        trainer.fit(MDN(3, 2, (4,), 2), good_x, good_y)


def test_diffusion_steps_must_divide_the_training_timesteps():
    model = DiffusionModel(1, 1, hidden_sizes=(8,), train_timesteps=16)
    assert model.sample(torch.zeros(2, 1), 1, n_steps=8).shape == (1, 2, 1)
    with pytest.raises(ValueError, match="n_steps must divide train_timesteps = 16"):
        model.sample(torch.zeros(2, 1), 1, n_steps=5)
    with pytest.raises(ValueError, match="must divide"):
        DiffusionModel(1, 1, train_timesteps=10, n_steps=16)


BOX_OBS = spaces.Box(-1.0, 1.0, (3,), np.float32)
BOX_ACT = spaces.Box(-0.5, 0.5, (2,), np.float32)


@pytest.mark.parametrize("name", sorted(PEERS))
def test_the_policy_acts_with_one_sample_and_a_fixed_noise_when_deterministic(tmp_path, name):
    policy = GenerativePolicy.from_model(tiny(name), BOX_OBS, BOX_ACT, noise_seed=3)
    obs = np.random.default_rng(0).uniform(-1, 1, (5, 3)).astype(np.float32)
    actions, state = policy.predict(obs)
    assert actions.shape == (5, 2) and state is None
    assert np.all(np.abs(actions) <= 0.5)  # clipped to the action space
    assert policy.predict(obs[0])[0].shape == (2,)
    # deterministic: the same noise for every row and call, so a row's action is its own.
    fixed, _ = policy.predict(obs, deterministic=True)
    alone, _ = policy.predict(obs[3:4], deterministic=True)
    np.testing.assert_array_equal(fixed[3:4], alone)
    expected = policy.model.generate(obs, policy.fixed_noise.expand(1, 5, 2))[0].numpy()
    np.testing.assert_allclose(fixed, np.clip(expected, -0.5, 0.5), atol=1e-6)
    # seeded: the same draws again; one generator per env: a row's draws are its own.
    policy.seed(4)
    first, _ = policy.predict(obs)
    policy.seed(4)
    np.testing.assert_array_equal(first, policy.predict(obs)[0])
    rows = policy.act(obs, [torch.Generator().manual_seed(i) for i in range(5)])
    row = policy.act(obs[2:3], [torch.Generator().manual_seed(2)])
    np.testing.assert_allclose(rows[2:3], row, atol=1e-6)
    # save and load: the same weights, fixed noise and seeded draws.
    policy.save(tmp_path / "policy.zip")
    loaded = GenerativePolicy.load(tmp_path / "policy.zip", device="cpu")
    assert (loaded.kind, loaded.noise_seed) == (name, 3)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], fixed)
    loaded.seed(4)
    np.testing.assert_array_equal(loaded.predict(obs)[0], first)


def test_the_policy_runs_in_sb3_evaluation_and_its_trainer_fits_it():
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=0)
    policy = GenerativePolicy(env.observation_space, env.action_space, kind="flow",
                              network_kwargs=dict(hidden_sizes=(8,), n_steps=2))
    obs = np.random.default_rng(1).uniform(-1, 1, (40, 3)).astype(np.float32)
    history = GenerativeTrainer(seed=0).fit(policy, obs, obs[:, :1], epochs=2, progress=False)
    assert len(history.loss) == 2
    assert policy.model.target_normalizer.mean.shape == (1,)
    mean_return, _ = evaluate_policy(policy, env, n_eval_episodes=2)
    assert np.isfinite(mean_return)


def test_the_policy_is_refused_by_ppo_and_for_other_spaces():
    with pytest.raises(TypeError, match="not a policy for PPO or A2C"):
        PPO(GenerativePolicy, "Pendulum-v1")
    with pytest.raises(ValueError, match="Box action space"):
        GenerativePolicy(BOX_OBS, spaces.Discrete(3))
    with pytest.raises(ValueError, match="unknown kind"):
        GenerativePolicy(BOX_OBS, BOX_ACT, kind="gan")
    with pytest.raises(ValueError, match="spaces need 3 to 2"):
        GenerativePolicy.from_model(FlowModel(4, 2, (8,)), BOX_OBS, BOX_ACT)
