"""Stage 1 of the run: the demonstrations, collected once and cached in the run folder.

iLQG controllers from ``n_conditions`` initial states, each rolled out ``n_rollouts`` times in
PyBullet (`snnpc.tasks.quadrotor.collect_demonstrations`), saved as the run folder's
``demos.npz``, with the controllers that flew them (``demo_controllers.npz``); a run refuses
to train on them when too many crashed (`DemoCrashRateError`).
"""

from __future__ import annotations

from concurrent.futures import Executor
from pathlib import Path

import gps
from snnpc.runfolder import has_artifact, write_artifact
from snnpc.settings import ENV_ID, Seeds, Settings
from snnpc.tasks import quadrotor
from snnpc.workers import check_parallelism

#: The demonstrations' iLQG controllers, one per condition and planned side
#: (`quadrotor.LocalControllers`), kept beside ``demos.npz`` for mirror-descent GPS.
CONTROLLERS_FILE = "demo_controllers.npz"


class DemoCrashRateError(RuntimeError):
    """More demonstrations crashed than `Settings.max_demo_crash_rate` allows."""


def _checked_crash_rate(settings: Settings, dataset: gps.DemoDataset,
                        path: Path) -> gps.DemoDataset:
    """``dataset`` (saved at ``path``), if it crashes no more than the settings allow.

    Raises:
        DemoCrashRateError: its crash rate exceeds ``settings.max_demo_crash_rate``.
    """
    summary = quadrotor.demonstration_summary(dataset)
    if summary["crash_rate"] > settings.max_demo_crash_rate:
        reasons = ", ".join(f"{reason} {count}" for reason, count in
                            summary["crash_reasons"].items())
        crashed = sum(summary["crash_reasons"].values())
        raise DemoCrashRateError(
            f"{crashed} of {len(dataset)} demonstrations in {path} crashed ({reasons}): crash "
            f"rate {summary['crash_rate']:.2f} exceeds max_demo_crash_rate = "
            f"{settings.max_demo_crash_rate}, so nothing is trained on them. Check the "
            f"settings that shape them (start_offset, action_mode, demo_temperature, ...), or "
            f"set max_demo_crash_rate up to 1 to train on them anyway (other settings: use "
            f"another run folder, or --force)")
    return dataset


def demonstrations(settings: Settings, run: Path, seeds: Seeds, workers: int = 1,
                   progress: bool = True, executor: Executor | None = None) -> gps.DemoDataset:
    """The cached demonstrations of the run, collected (and cached) on first use.

    Args:
        settings: the run's settings.
        run: the run folder.
        seeds: the run's seeds.
        workers: processes (`snnpc.workers.process_pool`) for one condition each; 1: this
            process, or ``executor``.
        progress: show a progress bar over conditions.
        executor: any `concurrent.futures.Executor` (a Dask or Ray one, see `snnpc.executors`)
            to solve and roll out the conditions on; then ``workers`` stays 1. The dataset is
            the same whatever runs it.

    Raises:
        DemoCrashRateError: more of them crashed than ``settings.max_demo_crash_rate``; they
            stay cached in the run folder.
    """
    check_parallelism(workers, executor)
    path = run / "demos.npz"
    if has_artifact(run, path):
        return _checked_crash_rate(settings, gps.DemoDataset.load(path), path)
    dataset, controllers = quadrotor.collect_demonstrations_and_controllers(
        ENV_ID, n_conditions=settings.n_conditions, n_rollouts=settings.n_rollouts,
        seed=seeds.demonstrations, n_workers=workers, executor=executor, progress=progress,
        settings=quadrotor.DemoSettings(
            temperature=settings.demo_temperature,
            weights=quadrotor.ObstacleCostWeights(lateral_position=settings.demo_lateral_weight),
        ),
        **settings.env_kwargs,
    )
    write_artifact(run, run / CONTROLLERS_FILE, controllers.save)
    write_artifact(run, path, dataset.save)
    return _checked_crash_rate(settings, dataset, path)
