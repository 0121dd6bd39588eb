"""Stage 4 of the run: guided policy search beyond the first iteration (mirror-descent GPS).

With ``Settings.gps_iterations`` > 1, every guided policy of the first iteration (the MLP, the
SNN of ``epochs`` epochs and the MDN, those of ``Settings.gps_methods`` that the run trains)
goes through the same loop (`snnpc.tasks.quadrotor.mdgps`): each iteration samples the policy
itself from every training condition (``gps_sampling="policy"``) or the local controllers
(``"controllers"``), moves each (condition, side) controller within the KL step of the
policy's linearization, and fine-tunes the policy on the new controllers' actions; each
iteration's policy is flown from the test conditions like the other rows
(`gps_policy_search`).
"""

from __future__ import annotations

import json
import time
from concurrent.futures import Executor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from torch import nn
from tqdm.auto import tqdm

import gps
from snn_policy import EMTrainer
from snnpc.evaluation import PolicyRollout, summarize
from snnpc.policy_files import env_record_path
from snnpc.runfolder import (
    ArtifactError,
    has_artifact,
    write_artifact,
    write_json_artifact,
    write_json_atomic,
    write_text_atomic,
)
from snnpc.settings import ENV_ID, METHOD_KINDS, Seeds, Settings
from snnpc.stages.demonstrations import CONTROLLERS_FILE
from snnpc.stages.evaluation import evaluate, make_actor
from snnpc.stages.training import load_model, save_env_record, save_model, train
from snnpc.tasks import quadrotor
from snnpc.tasks.quadrotor.mdgps import floor_target_covariances


def first_method_name(settings: Settings, kind: str) -> str:
    """Table 1's row of a guided kind after the supervised phase: ``MLP``, ``SNN(e)``, ``MDN``."""
    return f"SNN({settings.epochs})" if kind == "SNN" else kind


def gps_method_name(settings: Settings, iteration: int, kind: str = "SNN") -> str:
    """Table 1's row of ``kind`` after MDGPS iteration ``iteration`` >= 2: ``SNN(e) itK``, ..."""
    return f"{first_method_name(settings, kind)} it{iteration}"


def initial_controllers(settings: Settings, run: Path, dataset: gps.DemoDataset,
                         executor: Executor | None, progress: bool
                         ) -> quadrotor.LocalControllers:
    """The demonstrations' iLQG controllers, as the demonstrations stage kept them.

    A run folder whose demonstrations were collected before the stage kept their controllers
    (no ``demo_controllers.npz``) has them solved again, once (iLQG is deterministic: the
    same controllers), and kept there.
    """
    path = run / CONTROLLERS_FILE
    if has_artifact(run, path):
        return quadrotor.LocalControllers.load(path)
    controllers = quadrotor.LocalControllers.solve(dataset, executor=executor,
                                                   progress=progress)
    write_artifact(run, path, controllers.save)
    return controllers


def mdgps_seed(settings: Settings, run: Path, dataset: gps.DemoDataset,
                controllers: quadrotor.LocalControllers, trained: dict[str, Any],
                seed_index: int, kind: str, progress: bool, executor: Executor | None = None
                ) -> tuple[dict[int, nn.Module], list[dict]]:
    """MDGPS iterations 2.. of one seed and guided kind; each one cached as it ends.

    Iteration ``k`` writes into ``gps/seed{r}/it{k}/{kind}/``: ``samples.npz`` (the samples,
    with the new controllers' targets and the episodes' outcomes), ``controllers.npz`` (after
    the C-step), ``policy.pt`` and ``history.json`` (the S-step) and ``record.json``
    (`quadrotor.mdgps.iteration_record`). A rerun replays the saved samples through the phase,
    which recomputes its local models and C-steps (cheap and deterministic) and must find the
    saved controllers again, and reloads the saved policy. Its draws come from
    ``SeedSequence(seed, spawn_key=(2 + r, 2, k, 0, j))`` (sampling, one child per controller
    or condition) and ``(2 + r, 2, k, 1, j)`` (training), ``j`` the kind's index in
    `snnpc.settings.METHOD_KINDS`: beside seed ``r``'s training and evaluation seeds (`Seeds`),
    whatever ``n_seeds`` and whichever kinds are guided.

    Args:
        settings: the run's settings.
        run: the run folder.
        dataset: the demonstrations.
        controllers: their local controllers.
        trained: what `snnpc.stages.training.train` returned for the seed.
        seed_index: ``r``.
        kind: ``"MLP"``, ``"SNN"`` or ``"MDN"``.
        progress: show progress bars.
        executor: where the policy's samples are flown (one task per condition); None: here.

    Returns:
        The policy after each iteration ``k`` and the iterations' records, in order.
    """
    policy = trained["models"][first_method_name(settings, kind)]
    fitted = trained["histories"][kind].get("precision_scale", 1.0)
    scale = settings.precision_scale * (fitted if settings.gps_fitted_scale else 1.0)
    sampler, phase = _sampler_and_phase(settings, dataset, controllers, executor)
    trajectory_phase = _CachedPhase(settings, run, seed_index, kind, controllers, sampler, phase)
    bar = tqdm(total=settings.gps_iterations - 1, desc=f"MDGPS {kind} seed {seed_index}",
               disable=not progress)
    s_step = _CachedSStep(settings, run, seed_index, kind, dataset, policy, scale, progress,
                          bar)
    search: gps.GuidedPolicySearch[nn.Module] = gps.GuidedPolicySearch(
        s_step, trajectory_phase, n_iterations=settings.gps_iterations)
    try:
        # Iteration 1 is the supervised phase the pipeline ran; GPS counts from 0.
        result = search.run(policy, first_iteration=1)
    finally:
        bar.close()
        sampler.close()
    return ({k: p for k, p in enumerate(result.policies, start=2)}, list(result.records))


class _CachedPhase:
    """MDGPS's trajectory phase for `gps.GuidedPolicySearch`, each iteration cached.

    GPS iteration ``i`` is the run's iteration ``k = i + 1`` (the supervised phase is the
    first). Its samples are drawn (and saved), or the saved ones replayed through the phase,
    which must give the saved controllers again; the phase returns the S-step's targets and the
    iteration's record (saved too).
    """

    policy_aware = True  # the phase's C-steps are constrained to the current policy

    def __init__(self, settings: Settings, run: Path, seed_index: int, kind: str,
                 controllers: quadrotor.LocalControllers,
                 sampler: quadrotor.QuadrotorSampler | quadrotor.QuadrotorPolicySampler,
                 phase: gps.MDGPSPhase) -> None:
        self.settings, self.run, self.seed_index, self.kind = settings, run, seed_index, kind
        self.controllers, self.sampler, self.phase = controllers, sampler, phase

    def __call__(self, iteration: int, policy: nn.Module) -> gps.PhaseOutput:
        k = iteration + 1
        cache = _IterationCache.of(self.run, self.seed_index, k, self.kind)
        replay = cache.samples()
        self.sampler.begin(_iteration_seed(self.settings, self.seed_index, self.kind, k, 0),
                           replay)
        follower = quadrotor.ComponentFollowingPolicy.of(policy, self.sampler.actions_for)
        output = self.phase(iteration, follower)
        samples = replay
        if samples is None:
            samples = self.sampler.dataset(output.dataset, {
                "iteration": k, "seed_index": self.seed_index, "method": self.kind})
            cache.save_samples(samples)
        cache.check_controllers(self.controllers.replace(self.phase.controllers))
        targets = quadrotor.episode_targets(
            samples if self.settings.gps_target_covariances == "controllers"
            else floor_target_covariances(samples, self.controllers))
        record = quadrotor.iteration_record(output.record, self.sampler.outcomes,
                                            follower.chosen, k)
        cache.save_record(record)
        return gps.PhaseOutput(targets, record)


class _CachedSStep:
    """MDGPS's S-step for `gps.GuidedPolicySearch`: the policy fine-tuned by EM, cached.

    Called once per iteration, in order, with the iteration's targets; it trains on every
    iteration's targets and the demonstrations (``gps_train_on="all"``) or on the latest, and
    reloads the policy an earlier run of the iteration saved.
    """

    def __init__(self, settings: Settings, run: Path, seed_index: int, kind: str,
                 demonstrations: gps.DemoDataset, policy: nn.Module, precision_scale: float,
                 progress: bool, bar: tqdm) -> None:
        self.settings, self.run, self.seed_index, self.kind = settings, run, seed_index, kind
        self.precision_scale, self.progress, self.bar = precision_scale, progress, bar
        self.targets = [demonstrations]  # the S-step's data so far
        self.policy = policy  # the supervised phase's, then each S-step's

    def __call__(self, targets: gps.DemoDataset) -> nn.Module:
        self.targets.append(targets)
        k = len(self.targets)  # the demonstrations, then one targets set per iteration 2..k
        cache = _IterationCache.of(self.run, self.seed_index, k, self.kind)
        saved = cache.policy(self.kind, self.settings)
        if saved is None:
            data = self.targets if self.settings.gps_train_on == "all" else targets
            self.policy, history = _s_step(
                self.settings, self.policy, data,
                _iteration_seed(self.settings, self.seed_index, self.kind, k, 1),
                self.precision_scale, self.progress)
            cache.save_policy(self.policy, history, self.settings)
        else:
            self.policy = saved
        self.bar.update()
        return self.policy


def _iteration_seed(settings: Settings, seed_index: int, kind: str, iteration: int,
                   stage: int) -> np.random.SeedSequence:
    """The seed of a stage of MDGPS iteration ``iteration`` of a seed and guided kind.

    ``SeedSequence(settings.seed, spawn_key=(2 + seed_index, 2, iteration, stage, j))``, ``j``
    the kind's index in `snnpc.settings.METHOD_KINDS`: stage 0 draws the samples, stage 1 the
    S-step's training.
    """
    return np.random.SeedSequence(settings.seed, spawn_key=(
        2 + seed_index, 2, iteration, stage, METHOD_KINDS.index(kind)))


def _sampler_and_phase(settings: Settings, dataset: gps.DemoDataset,
                       controllers: quadrotor.LocalControllers, executor: Executor | None
                       ) -> tuple[quadrotor.QuadrotorSampler | quadrotor.QuadrotorPolicySampler,
                                  gps.MDGPSPhase]:
    """The sampler ``settings.gps_sampling`` asks for and the MDGPS phase that draws from it.

    Args:
        settings: the run's settings (the sampling, the samples, the KL step, the env).
        dataset: the demonstrations (their settings give the cost).
        controllers: the initial local controllers.
        executor: where the policy's samples are flown; None: here.
    """
    settings_of_demos = quadrotor.demo_settings(dataset)
    if settings.gps_sampling == "policy":
        policy_sampler = quadrotor.QuadrotorPolicySampler(
            controllers, settings.gps_samples, ENV_ID, executor=executor,
            draws=settings.snn_draws, **settings.env_kwargs)
        return policy_sampler, quadrotor.mdgps_phase(controllers, None, settings_of_demos,
                                                     settings.gps_kl_step,
                                                     policy_sampler=policy_sampler)
    sampler = quadrotor.QuadrotorSampler(controllers, settings.gps_samples, ENV_ID,
                                         **settings.env_kwargs)
    return sampler, quadrotor.mdgps_phase(controllers, sampler, settings_of_demos,
                                          settings.gps_kl_step)


def _s_step(settings: Settings, policy: nn.Module,
            targets: gps.DemoDataset | list[gps.DemoDataset], seed: np.random.SeedSequence,
            precision_scale: float, progress: bool) -> tuple[nn.Module, dict[str, Any]]:
    """One iteration's S-step: ``policy`` fine-tuned by EM on ``targets``.

    Args:
        settings: the run's settings (the EM settings and ``gps_epochs``).
        policy: the current policy (left unchanged).
        targets: the S-step's data (`quadrotor.s_step`).
        seed: the training's seed (its first generated word).
        precision_scale: the factor on the targets' precisions.
        progress: show a progress bar.

    Returns:
        The fine-tuned copy and its training history, with its ``seconds``.
    """
    trainer = EMTrainer(n_samples=settings.n_samples, lr=settings.lr,
                        weight_decay=settings.weight_decay, batch_size=settings.batch_size,
                        seed=int(seed.generate_state(1)[0]), annealing=None,
                        init_output=False, lr_schedule="constant")  # fine-tuning (Settings)
    epochs = settings.epochs if settings.gps_epochs is None else settings.gps_epochs
    start = time.perf_counter()
    tuned, history = quadrotor.s_step(policy, targets, trainer, epochs, precision_scale,
                                      progress)
    return tuned, {**history.to_dict(), "seconds": time.perf_counter() - start}


@dataclass(frozen=True)
class _IterationCache:
    """What one MDGPS iteration of a seed and kind keeps in the run folder.

    Every file is a checksummed artifact of ``run`` in ``gps/seed{r}/it{k}/{kind}/``; a reader
    returns None while the run holds no such file (a fresh iteration), so the loop computes
    it and a writer saves it.

    Attributes:
        run: the run folder.
        folder: the iteration's folder in it.
    """

    run: Path
    folder: Path

    @classmethod
    def of(cls, run: Path, seed_index: int, iteration: int, kind: str) -> _IterationCache:
        """The cache of iteration ``iteration`` of seed ``seed_index`` and guided ``kind``."""
        return cls(run, run / "gps" / f"seed{seed_index}" / f"it{iteration}" / kind)

    def samples(self) -> gps.DemoDataset | None:
        """The iteration's saved samples (``samples.npz``), to replay."""
        path = self.folder / "samples.npz"
        return gps.DemoDataset.load(path) if has_artifact(self.run, path) else None

    def save_samples(self, samples: gps.DemoDataset) -> None:
        """Save the samples drawn, with the new controllers' targets."""
        write_artifact(self.run, self.folder / "samples.npz", samples.save)

    def check_controllers(self, controllers: quadrotor.LocalControllers) -> None:
        """Save the controllers after the C-step, or check them against those saved.

        Raises:
            ArtifactError: the saved controllers differ from ``controllers`` (which the saved
                samples gave again).
        """
        path = self.folder / "controllers.npz"
        if not has_artifact(self.run, path):
            write_artifact(self.run, path, controllers.save)
        elif not quadrotor.LocalControllers.load(path).matches(controllers):
            raise ArtifactError(f"{path} differs from the controllers that its saved samples "
                                f"give again; delete {self.folder} to recompute it, or rerun "
                                f"with --force to start the run afresh")

    def policy(self, kind: str, settings: Settings) -> nn.Module | None:
        """The policy the S-step saved (``policy.pt``, with its ``history.json``).

        A policy saved before policy files had env records gets its record now.
        """
        policy_path, history_path = self.folder / "policy.pt", self.folder / "history.json"
        if not (has_artifact(self.run, policy_path) and has_artifact(self.run, history_path)):
            return None
        policy = load_model(kind, policy_path)
        if not has_artifact(self.run, env_record_path(policy_path)):
            save_env_record(policy, self.run, policy_path, settings)
        return policy

    def save_policy(self, policy: nn.Module, history: dict[str, Any],
                    settings: Settings) -> None:
        """Save the S-step's history and policy (with its env record)."""
        write_json_artifact(self.run, self.folder / "history.json", history)
        save_model(policy, self.run, self.folder / "policy.pt", settings)

    def save_record(self, record: dict[str, Any]) -> None:
        """Save the iteration's record, unless the run holds it already."""
        path = self.folder / "record.json"
        if not has_artifact(self.run, path):
            write_json_artifact(self.run, path, record)

    def rollouts(self) -> list[PolicyRollout] | None:
        """The test rollouts of the iteration's policy (``evaluation.json``)."""
        path = self.folder / "evaluation.json"
        if not has_artifact(self.run, path):
            return None
        return [PolicyRollout.from_dict(item) for item in json.loads(path.read_text())["rollouts"]]

    def save_rollouts(self, rollouts: list[PolicyRollout]) -> None:
        """Save the test rollouts of the iteration's policy."""
        write_json_artifact(self.run, self.folder / "evaluation.json",
                            {"rollouts": [x.to_dict() for x in rollouts]})


def _mean_rows(per_seed_rows: list[list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """Per row (kind and iteration), the means over seeds of its numbers.

    Lists (per controller) are left to the seeds' rows; a number missing (``None``) in some
    seed is averaged over the others, and stays ``None`` in all.
    """
    rows = []
    for i, row in enumerate(per_seed_rows[0]):
        mean: dict[str, Any] = {}
        for key, value in row.items():
            if isinstance(value, list):
                continue
            values = [seed_rows[i][key] for seed_rows in per_seed_rows]
            numbers = [v for v in values if isinstance(v, (int, float))
                       and not isinstance(v, bool)]
            if key == "iteration" or not numbers:
                mean[key] = value
            else:
                mean[key] = float(np.mean(numbers))
        rows.append(mean)
    return rows


def gps_policy_search(settings: Settings, run: Path, dataset: gps.DemoDataset,
                      test_states: np.ndarray, seeds: Seeds, results: dict[str, Any],
                      progress: bool = True, executor: Executor | None = None
                      ) -> dict[str, Any]:
    """Iterations 2 to ``settings.gps_iterations``: MDGPS after the supervised phase.

    Per seed and guided kind (``settings.gps_kinds``), from its trained policy (`mdgps_seed`):
    the demonstrations' iLQG controllers, one per condition and side (kept by the
    demonstrations stage, ``demo_controllers.npz``), are the local controllers; each iteration
    samples the policy from every condition, each sample going to the controller of the side
    it passed (``gps_sampling="policy"``), or the controllers themselves (``"controllers"``);
    each C-step keeps a controller within the KL step of the policy's component that its samples
    follow (`quadrotor.ComponentFollowingPolicy`, the env's analytic model as the local
    dynamics), and the policy is fine-tuned on the new controllers by EM. Each iteration's
    policy is flown from the test states like the other rows
    (``gps/seed{r}/it{k}/{kind}/evaluation.json``).

    The report written by `snnpc.report.write_report` is amended: ``results.json`` gets the
    rows ``MLP itK``, ``SNN(e) itK`` and ``MDN itK`` in ``methods`` (each after its first
    row) and a ``gps`` entry (per kind and iteration, means over seeds and per seed: the
    samples' mean cost and crash rate, KL and its bound, eta, the step multiplier, the
    controllers kept for want of samples, the policy's test crash rate and side entropy;
    iteration 1 is the supervised phase, with the demonstrations' crash rate and no C-step);
    ``table1.md`` gets the same rows and a per-iteration table; ``gps_iterations.png`` plots
    cost, crash rate and KL per iteration.

    Args:
        settings: the run's settings (``gps_iterations`` > 1).
        run: the run folder, with the first iteration's models and report.
        dataset: the demonstrations.
        test_states: the test conditions' initial states, ``(n, 12)``.
        seeds: the run's seeds.
        results: what `write_report` returned.
        progress: show progress bars.
        executor: where the controllers are solved, the policy's samples and the test
            rollouts flown (as in `snnpc.pipeline.reproduce`); the controllers' samples are
            drawn here.

    Returns:
        The amended results.
    """
    start = time.perf_counter()
    controllers = initial_controllers(settings, run, dataset, executor, progress)
    per_seed_rows, per_seed_evaluations = [], []
    for r in range(settings.n_seeds):
        trained = train(settings, run, dataset, r, seeds, progress)
        rows: list[dict[str, Any]] = []
        evaluations: dict[str, dict[str, Any]] = {}
        for kind in settings.gps_kinds:
            policies, records = mdgps_seed(settings, run, dataset, controllers, trained, r,
                                            kind, progress, executor)
            rows.append(_first_row(settings, results, kind, r))
            for record, (k, policy) in zip(records, policies.items(), strict=True):
                name = gps_method_name(settings, k, kind)
                evaluations[name] = _evaluation(settings, run, policy, test_states, seeds, r,
                                                k, kind, progress, executor)
                summary = evaluations[name]["summary"]
                rows.append({**record, "policy": first_method_name(settings, kind),
                             "method": name, "policy_crash_rate": summary["crash_rate"],
                             "policy_side_entropy": summary["side_entropy"]})
        per_seed_rows.append(rows)
        per_seed_evaluations.append(evaluations)
    return _write_gps_report(settings, run, results, per_seed_rows, per_seed_evaluations,
                             controllers, time.perf_counter() - start)


def _first_row(settings: Settings, results: dict[str, Any], kind: str, seed_index: int
               ) -> dict[str, Any]:
    """The per-iteration row of iteration 1 (the supervised phase) of a seed and guided kind.

    Its samples' crash rate is the demonstrations', it has no C-step, and its policy's test
    crash rate and side entropy are those that `write_report`'s results hold for the seed.
    """
    first = first_method_name(settings, kind)
    summary = results["methods"][first]["per_seed"][seed_index]
    return {"iteration": 1, "policy": first, "method": first, "sampling": None,
            "cost": None, "crash_rate": results["demonstrations"]["crash_rate"],
            "kl": None, "kl_bound": None, "eta": None, "step_multiplier": None,
            "policy_crash_rate": summary["crash_rate"],
            "policy_side_entropy": summary["side_entropy"]}


def _evaluation(settings: Settings, run: Path, policy: nn.Module, test_states: np.ndarray,
                seeds: Seeds, seed_index: int, iteration: int, kind: str, progress: bool,
                executor: Executor | None) -> dict[str, Any]:
    """An iteration's policy flown from the test states, or its rollouts read from the run.

    Args:
        settings: the run's settings.
        run: the run folder (the rollouts' file: ``gps/seed{r}/it{k}/{kind}/evaluation.json``).
        policy: the policy after the iteration.
        test_states: the test conditions' initial states, ``(n, 12)``.
        seeds: the run's seeds (the seed's evaluation seed).
        seed_index: ``r``.
        iteration: ``k``.
        kind: the guided kind.
        progress: show a progress bar.
        executor: where the rollouts are flown; None: here.

    Returns:
        ``summary`` (`snnpc.evaluation.summarize`) and ``rollouts`` (as dicts).
    """
    cache = _IterationCache.of(run, seed_index, iteration, kind)
    rollouts = cache.rollouts()
    if rollouts is None:
        actor = make_actor(policy, seeds.evaluation[seed_index], settings.snn_draws)
        rollouts = evaluate(settings, actor, test_states, progress=progress,
                            desc=gps_method_name(settings, iteration, kind), executor=executor)
        cache.save_rollouts(rollouts)
    return {"summary": summarize(rollouts), "rollouts": [x.to_dict() for x in rollouts]}


def _write_gps_report(settings: Settings, run: Path, results: dict[str, Any],
                      per_seed_rows: list[list[dict[str, Any]]],
                      per_seed_evaluations: list[dict[str, dict[str, Any]]],
                      controllers: quadrotor.LocalControllers, seconds: float
                      ) -> dict[str, Any]:
    """Amend the report with the iterations' rows and table (see `gps_policy_search`).

    Args:
        settings: the run's settings.
        run: the run folder (``results.json``, ``table1.md``, ``gps_iterations.png``).
        results: what `write_report` returned.
        per_seed_rows: per seed, the per-iteration rows of every guided kind.
        per_seed_evaluations: per seed, the evaluation of each iteration's row.
        controllers: the initial local controllers.
        seconds: how long the iterations took, s.

    Returns:
        The amended results.
    """
    from snnpc.report import aggregate, table1_markdown  # matplotlib only when reporting

    kinds = settings.gps_kinds
    iterated = {kind: aggregate(per_seed_evaluations,
                                [gps_method_name(settings, k, kind)
                                 for k in range(2, settings.gps_iterations + 1)])
                for kind in kinds}
    firsts = {first_method_name(settings, kind): kind for kind in kinds}
    methods: dict[str, Any] = {}
    for name, row in results["methods"].items():
        methods[name] = row
        if name in firsts:
            methods.update(iterated[firsts[name]])
    rows = _mean_rows(per_seed_rows)
    results = {**results, "methods": methods,
               "gps": {"iterations": rows, "per_seed": per_seed_rows,
                       "kl_step": settings.gps_kl_step, "samples": settings.gps_samples,
                       "sampling": settings.gps_sampling, "methods": list(kinds),
                       "controllers": {"conditions": controllers.condition_ids.tolist(),
                                       "sides": list(controllers.sides)},
                       "dynamics": "analytic (QuadrotorDynamics linearized along the samples)",
                       "seconds": seconds}}
    write_json_atomic(run / "results.json", results)
    write_text_atomic(run / "table1.md", table1_markdown(
        methods, settings.to_dict(), quick=settings.is_quick(settings.to_dict())) + "\n"
                      + quadrotor.iterations_markdown(rows))
    quadrotor.plot_iterations(run / "gps_iterations.png", rows)
    return results
