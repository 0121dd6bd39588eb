"""The command line generated from the settings: every option reaches its field, once."""

import argparse
import dataclasses

import pytest

from snnpc.commands import benchmark, reproduce
from snnpc.setting_options import add_setting_arguments, option, setting_overrides
from snnpc.settings import QUICK_SIZES, Settings


def reproduce_parser():
    parser = argparse.ArgumentParser()
    reproduce.add_arguments(parser)
    return parser


def optioned():
    return [f for f in dataclasses.fields(Settings) if "cli" in f.metadata]


def test_every_optioned_setting_has_one_option_showing_its_default():
    help_text = " ".join(reproduce_parser().format_help().split())
    for f in optioned():
        flag = f.metadata["cli"]["flag"] or "--" + f.name.replace("_", "-")
        assert help_text.count(f" {flag} ") + help_text.count(f"[{flag} ") >= 1, flag
    assert "(15; --quick: 2)" in help_text  # n_conditions, with its quick size
    assert QUICK_SIZES["n_conditions"] == 2 and Settings().n_conditions == 15


def test_options_not_given_leave_the_defaults():
    args = reproduce_parser().parse_args([])
    assert setting_overrides(args, Settings) == {}


def test_every_option_reaches_its_field():
    line = ["--seed", "3", "--seeds", "2", "--conditions", "4", "--rollouts", "3",
            "--obs-mode", "laser", "--action-mode", "velocity", "--start-offset", "0.1",
            "--snn-draws", "episode", "--lr-schedule", "constant", "--fan-out-std", "none",
            "--methods", "MLP", "SNN", "--test-rollouts", "7", "--max-demo-crash-rate", "0.5",
            "--gps-iterations", "2", "--gps-kl-step", "0.1", "--gps-samples", "3",
            "--gps-sampling", "controllers", "--gps-methods", "SNN", "--gps-target-covariances",
            "controllers", "--gps-train-on", "newest", "--gps-epochs", "4",
            "--no-gps-fitted-scale"]
    overrides = setting_overrides(reproduce_parser().parse_args(line), Settings)
    assert set(overrides) == {f.name for f in optioned()}
    settings = Settings(**overrides)
    assert (settings.seed, settings.n_seeds, settings.n_conditions, settings.n_rollouts) == (
        3, 2, 4, 3)
    assert (settings.obs_mode, settings.action_mode, settings.start_offset) == (
        "laser", "velocity", 0.1)
    assert settings.fan_out_std is None and settings.methods == ("MLP", "SNN")
    assert settings.gps_methods == ("SNN",) and settings.gps_fitted_scale is False
    assert settings.gps_epochs == 4 and settings.max_demo_crash_rate == 0.5


def test_a_bad_value_is_refused_by_the_parser(capsys):
    with pytest.raises(SystemExit):
        reproduce_parser().parse_args(["--fan-out-std", "-2"])
    assert "a number > 0 or none" in capsys.readouterr().err


def test_the_benchmark_takes_the_quadrotors_env_options_from_the_same_fields():
    parser = argparse.ArgumentParser()
    benchmark.add_arguments(parser)
    args = parser.parse_args(["--obs-mode", "laser", "--start-offset", "0.2"])
    assert setting_overrides(args, Settings, benchmark.QUADROTOR_OPTIONS) == {
        "obs_mode": "laser", "start_offset": 0.2}


def test_an_unknown_option_name_is_refused():
    @dataclasses.dataclass
    class Small:
        size: int = dataclasses.field(default=1, metadata=option("a size"))
        plain: int = 2

    parser = argparse.ArgumentParser()
    add_setting_arguments(parser, Small)
    assert setting_overrides(parser.parse_args(["--size", "5"]), Small) == {"size": 5}
    with pytest.raises(KeyError, match="no option for 'plain'"):
        add_setting_arguments(argparse.ArgumentParser(), Small, ["plain"])
