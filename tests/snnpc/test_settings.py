"""Impossible settings are refused: starts beyond the env's bound at once, and demonstrations
that mostly crash before anything is trained on them."""

import math

import numpy as np
import pytest

import gps
from snnpc import pipeline
from snnpc.cli import main
from snnpc.runfolder import open_run_folder
from snnpc.settings import Settings
from snnpc.stages import demonstrations
from snnpc.stages.demonstrations import DemoCrashRateError
from snnpc.tasks import quadrotor


@pytest.mark.parametrize("offset", [3.0, 5.0])
def test_starts_beyond_the_lateral_bound_are_refused(offset):
    with pytest.raises(ValueError, match=r"start_offset must be below the env's lateral_bound "
                                         r"of 3\.0 m"):
        Settings(start_offset=offset)


def test_starts_within_the_lateral_bound_are_accepted():
    assert Settings(start_offset=2.9).env_kwargs["start_offset"] == 2.9


def test_the_command_line_refuses_an_out_of_bounds_start_before_any_work(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["reproduce", "--start-offset", "5", "--out", str(out), "--no-progress"]) == 2
    assert "start_offset must be below the env's lateral_bound" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("rate", [-0.1, 1.5, float("nan")])
def test_the_crash_rate_threshold_is_a_fraction(rate):
    with pytest.raises(ValueError, match="max_demo_crash_rate must be a fraction in"):
        Settings(max_demo_crash_rate=rate)


def test_the_crash_rate_threshold_is_a_saved_setting():
    assert Settings().max_demo_crash_rate == 0.2
    assert Settings(max_demo_crash_rate=0.5).to_dict()["max_demo_crash_rate"] == 0.5


def demos(crash_reasons: list[str | None]) -> gps.DemoDataset:
    """A small dataset with one trajectory per crash reason (None: no crash)."""
    count = len(crash_reasons)
    return gps.DemoDataset(
        observations=[np.zeros((3, 2))] * count, actions=[np.zeros((3, 1))] * count,
        action_means=[np.zeros((3, 1))] * count,
        action_covariances=[np.ones((3, 1, 1))] * count, states=[np.zeros((4, 2))] * count,
        condition_ids=list(range(count)), success=[reason is None for reason in crash_reasons],
        crash_reasons=crash_reasons)


CRASHING = ["obstacle", "out_of_bounds", None, None, None]  # crash rate 0.4


@pytest.fixture
def collected(monkeypatch):
    """Make the pipeline's collection return the dataset put in the list it yields."""
    made: list[gps.DemoDataset] = []
    controller = gps.LinearGaussianController(np.zeros((3, 1, 2)), np.zeros((3, 1)),
                                              np.ones((3, 1, 1)))
    kept = quadrotor.LocalControllers((controller,), [0], ["left"], np.zeros((1, 2)))
    monkeypatch.setattr(demonstrations.quadrotor, "collect_demonstrations_and_controllers",
                        lambda *args, **kwargs: (made[0], kept))
    return made


def test_demonstrations_that_crash_too_often_are_refused_collected_and_cached(
        tmp_path, collected):
    collected.append(demos(CRASHING))
    settings = Settings.quick()
    seeds = pipeline.Seeds.from_settings(settings)
    with open_run_folder(tmp_path / "run", settings.to_dict()) as run:
        for attempt in ("collected", "loaded from the run folder"):
            with pytest.raises(DemoCrashRateError) as raised:
                demonstrations.demonstrations(settings, run, seeds, progress=False)
            message = str(raised.value)
            for part in ("2 of 5 demonstrations", "obstacle 1, out_of_bounds 1",
                         "crash rate 0.40 exceeds max_demo_crash_rate = 0.2",
                         "set max_demo_crash_rate", str(run / "demos.npz")):
                assert part in message, (attempt, part)
            collected.clear()  # the second attempt must load them, not collect them again


@pytest.mark.parametrize(("reasons", "threshold"), [
    (["ground", None, None, None, None], 0.2),  # exactly at the threshold
    (CRASHING, 1.0),  # asked to train on them anyway
])
def test_demonstrations_within_the_threshold_are_used(tmp_path, collected, reasons, threshold):
    collected.append(demos(reasons))
    settings = Settings.quick(max_demo_crash_rate=threshold)
    with open_run_folder(tmp_path / "run", settings.to_dict()) as run:
        dataset = demonstrations.demonstrations(
            settings, run, pipeline.Seeds.from_settings(settings), progress=False)
    assert dataset.crash_reasons == tuple(reasons)


def test_a_run_on_crashing_demonstrations_stops_before_training_and_writes_no_table(
        tmp_path, collected):
    collected.append(demos(CRASHING))
    out = tmp_path / "run"
    with pytest.raises(DemoCrashRateError, match=r"crash rate 0\.40"):
        pipeline.reproduce(Settings.quick(), out, progress=False)
    assert (out / "demos.npz").exists()
    assert not (out / "models").exists() and not (out / "table1.md").exists()


def test_the_command_line_reports_crashing_demonstrations_in_one_line(tmp_path, collected,
                                                                      capsys):
    collected.append(demos(CRASHING))
    out = tmp_path / "run"
    assert main(["reproduce", "--quick", "--out", str(out), "--no-progress"]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("snnpc reproduce: 2 of 5 demonstrations") and "\n" not in error
    assert not (out / "models").exists()
    collected.append(demos(CRASHING))
    assert main(["reproduce", "--quick", "--out", str(tmp_path / "anyway"), "--no-progress",
                 "--max-demo-crash-rate", "1.5"]) == 2
    assert "max_demo_crash_rate" in capsys.readouterr().err


def test_an_unknown_way_of_drawing_the_snn_configurations_is_refused():
    with pytest.raises(ValueError, match=r"snn_draws must be one of \('step', 'episode'\)"):
        Settings(snn_draws="sometimes")
    assert Settings(snn_draws="episode").to_dict()["snn_draws"] == "episode"


def laser_demonstrations(count: int = 2, steps: int = 10) -> gps.DemoDataset:
    """Random demonstrations shaped as the paper's (40 laser ranges, velocity set points)."""
    rng = np.random.default_rng(0)
    return gps.DemoDataset(
        observations=[rng.uniform(0, 5, (steps, 40))] * count,
        actions=[rng.uniform(-1, 1, (steps, 4))] * count,
        action_means=[rng.uniform(-1, 1, (steps, 4))] * count,
        action_covariances=[np.tile(0.1 * np.eye(4), (steps, 1, 1))] * count,
        states=[np.zeros((steps + 1, 12))] * count, condition_ids=list(range(count)),
        success=[True] * count, crash_reasons=[None] * count)


def test_the_learning_rate_schedule_is_checked_and_reaches_the_trainers():
    with pytest.raises(ValueError, match=r"lr_schedule must be one of \('constant', 'cosine'\)"):
        Settings(lr_schedule="linear")
    from snnpc.stages.training import fit_models

    dataset = laser_demonstrations()
    assert Settings().lr_schedule == "cosine"
    settings = Settings.quick(obs_mode="laser", action_mode="velocity",
                              methods=("MLP", "SNN"), rsnn=False, epochs=4, checkpoints=(4,))
    out = fit_models(settings, dataset, 0, pipeline.Seeds.from_settings(settings),
                     progress=False)
    lr = settings.lr
    # The SNN is annealed for round(0.5 * 4) = 2 epochs, then decays; the MLP, with nothing
    # to anneal, decays from the first epoch (1e-12: float round-off).
    assert out["histories"]["SNN"]["learning_rate"] == pytest.approx(
        [lr, lr, lr, lr * (1 + math.cos(math.pi / 2)) / 2], rel=1e-12)
    assert out["histories"]["MLP"]["learning_rate"] == pytest.approx(
        [lr * (1 + math.cos(math.pi * e / 4)) / 2 for e in range(4)], rel=1e-12)


# PyTorch draws the 15 x 2 weights from the Bernoulli units into the second layer from
# U(-1/sqrt(20), 1/sqrt(20)) (fan-in 20, std 0.13); one epoch of a few Adam steps of 1e-2 moves
# each by a few hundredths at most. The sample std of 30 draws of N(0, s^2) lies within 50% of
# s (about 4 of its relative standard errors, 13%).
@pytest.mark.parametrize("options, low, high", [({}, 0.5, 1.5), ({"fan_out_std": None}, 0.0, 0.3),
                                                ({"fan_out_std": 20.0}, 10.0, 30.0)],
                         ids=["default (1)", "none", "20"])
def test_the_fan_out_std_is_checked_and_reaches_the_snn_trainer(options, low, high):
    with pytest.raises(ValueError, match="fan_out_std must be a finite number > 0 or None"):
        Settings(fan_out_std=-1.0)
    from snnpc.stages.training import fit_models

    settings = Settings.quick(obs_mode="laser", action_mode="velocity", methods=("SNN",),
                              rsnn=False, epochs=1, checkpoints=(1,), **options)
    out = fit_models(settings, laser_demonstrations(), 0, pipeline.Seeds.from_settings(settings),
                     progress=False)
    snn = out["models"]["SNN(1)"].snn
    units = settings.snn_stochastic_sizes[0]
    assert low < float(snn.layers[1].linear.weight[:, :units].detach().std()) < high
