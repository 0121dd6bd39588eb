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
    """The demonstrations' iLQG controllers (``gps/controllers_it1.npz``), re-solved once."""
    path = run / "gps" / "controllers_it1.npz"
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
    epochs = settings.epochs if settings.gps_epochs is None else settings.gps_epochs
    history_of_targets: list[gps.DemoDataset] = [dataset]  # the S-step's data so far
    kind_index = METHOD_KINDS.index(kind)

    def seed_of(iteration: int, stage: int) -> np.random.SeedSequence:
        return np.random.SeedSequence(settings.seed, spawn_key=(2 + seed_index, 2, iteration,
                                                                stage, kind_index))

    settings_of_demos = quadrotor.demo_settings(dataset)
    sampler: quadrotor.QuadrotorSampler | quadrotor.QuadrotorPolicySampler
    if settings.gps_sampling == "policy":
        sampler = quadrotor.QuadrotorPolicySampler(controllers, settings.gps_samples, ENV_ID,
                                                   executor=executor, draws=settings.snn_draws,
                                                   **settings.env_kwargs)
        phase = quadrotor.mdgps_phase(controllers, None, settings_of_demos,
                                      settings.gps_kl_step, policy_sampler=sampler)
    else:
        sampler = quadrotor.QuadrotorSampler(controllers, settings.gps_samples, ENV_ID,
                                             **settings.env_kwargs)
        phase = quadrotor.mdgps_phase(controllers, sampler, settings_of_demos,
                                      settings.gps_kl_step)
    policies: dict[int, nn.Module] = {}
    records = []
    try:
        for k in tqdm(range(2, settings.gps_iterations + 1),
                      desc=f"MDGPS {kind} seed {seed_index}", disable=not progress):
            folder = run / "gps" / f"seed{seed_index}" / f"it{k}" / kind
            samples_path, controllers_path = folder / "samples.npz", folder / "controllers.npz"
            policy_path, history_path = folder / "policy.pt", folder / "history.json"
            replay = (gps.DemoDataset.load(samples_path) if has_artifact(run, samples_path)
                      else None)
            sampler.begin(seed_of(k, 0), replay)
            follower = quadrotor.ComponentFollowingPolicy.of(policy, sampler.actions_for)
            output = phase(k - 1, follower)
            samples = replay if replay is not None else sampler.dataset(
                output.dataset, {"iteration": k, "seed_index": seed_index, "method": kind})
            if replay is None:
                write_artifact(run, samples_path, samples.save)
            updated = controllers.replace(phase.controllers)
            if not has_artifact(run, controllers_path):
                write_artifact(run, controllers_path, updated.save)
            elif not quadrotor.LocalControllers.load(controllers_path).matches(updated):
                raise ArtifactError(f"{controllers_path} differs from the controllers that its "
                                    f"saved samples give again; delete {folder} to recompute "
                                    f"it, or rerun with --force to start the run afresh")
            targets = quadrotor.episode_targets(
                samples if settings.gps_target_covariances == "controllers"
                else floor_target_covariances(samples, controllers))
            history_of_targets.append(targets)
            if has_artifact(run, policy_path) and has_artifact(run, history_path):
                policy = load_model(kind, policy_path)
                if not has_artifact(run, env_record_path(policy_path)):  # saved before records
                    save_env_record(policy, run, policy_path, settings)
            else:
                trainer = EMTrainer(n_samples=settings.n_samples, lr=settings.lr,
                                    weight_decay=settings.weight_decay,
                                    batch_size=settings.batch_size,
                                    seed=int(seed_of(k, 1).generate_state(1)[0]),
                                    annealing=None, init_output=False,
                                    lr_schedule="constant")  # fine-tuning (Settings)
                start = time.perf_counter()
                policy, history = quadrotor.s_step(
                    policy, history_of_targets if settings.gps_train_on == "all" else targets,
                    trainer, epochs, scale, progress)
                write_json_artifact(run, history_path, {**history.to_dict(),
                                                        "seconds": time.perf_counter() - start})
                save_model(policy, run, policy_path, settings)
            record = quadrotor.iteration_record(output.record, sampler.outcomes,
                                                follower.chosen, k)
            if not has_artifact(run, folder / "record.json"):
                write_json_artifact(run, folder / "record.json", record)
            policies[k] = policy
            records.append(record)
    finally:
        sampler.close()
    return policies, records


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
    the demonstrations' iLQG controllers, one per condition and side (re-solved once,
    ``gps/controllers_it1.npz``), are the local controllers; each iteration samples the policy
    from every condition, each sample going to the controller of the side it passed
    (``gps_sampling="policy"``), or the controllers themselves (``"controllers"``); each
    C-step keeps a controller within the KL step of the policy's component that its samples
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
    from snnpc.report import aggregate, table1_markdown  # matplotlib only when reporting

    start = time.perf_counter()
    controllers = initial_controllers(settings, run, dataset, executor, progress)
    kinds = settings.gps_kinds
    per_seed_rows, per_seed_evaluations = [], []
    for r in range(settings.n_seeds):
        trained = train(settings, run, dataset, r, seeds, progress)
        rows: list[dict[str, Any]] = []
        evaluations: dict[str, dict[str, Any]] = {}
        for kind in kinds:
            first = first_method_name(settings, kind)
            policies, records = mdgps_seed(settings, run, dataset, controllers, trained, r,
                                            kind, progress, executor)
            summary = results["methods"][first]["per_seed"][r]
            rows.append({"iteration": 1, "policy": first, "method": first, "sampling": None,
                         "cost": None, "crash_rate": results["demonstrations"]["crash_rate"],
                         "kl": None, "kl_bound": None, "eta": None, "step_multiplier": None,
                         "policy_crash_rate": summary["crash_rate"],
                         "policy_side_entropy": summary["side_entropy"]})
            for record, (k, policy) in zip(records, policies.items(), strict=True):
                name = gps_method_name(settings, k, kind)
                path = run / "gps" / f"seed{r}" / f"it{k}" / kind / "evaluation.json"
                if has_artifact(run, path):
                    rollouts = [PolicyRollout.from_dict(item)
                                for item in json.loads(path.read_text())["rollouts"]]
                else:
                    actor = make_actor(policy, seeds.evaluation[r], settings.snn_draws)
                    rollouts = evaluate(settings, actor, test_states, progress=progress,
                                        desc=name, executor=executor)
                    write_json_artifact(run, path,
                                        {"rollouts": [x.to_dict() for x in rollouts]})
                evaluations[name] = {"summary": summarize(rollouts),
                                     "rollouts": [x.to_dict() for x in rollouts]}
                rows.append({**record, "policy": first, "method": name,
                             "policy_crash_rate": evaluations[name]["summary"]["crash_rate"],
                             "policy_side_entropy":
                                 evaluations[name]["summary"]["side_entropy"]})
        per_seed_rows.append(rows)
        per_seed_evaluations.append(evaluations)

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
                       "seconds": time.perf_counter() - start}}
    write_json_atomic(run / "results.json", results)
    write_text_atomic(run / "table1.md", table1_markdown(
        methods, settings.to_dict(), quick=settings.is_quick(settings.to_dict())) + "\n"
                      + quadrotor.iterations_markdown(rows))
    quadrotor.plot_iterations(run / "gps_iterations.png", rows)
    return results
