"""The report of MDGPS's iterations: cost, crash rate and KL per iteration, as a figure and a table.

Both take the rows `snnpc.stages.policy_search.gps_policy_search` builds, one per policy and
iteration (its :func:`~snnpc.tasks.quadrotor.iteration_record` and the policy's test
rollouts), means over seeds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any


def plot_iterations(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    """Cost, crash rate and KL per iteration (``gps_iterations.png``), written atomically.

    Args:
        path: the PNG to write.
        rows: per policy and iteration, ``iteration``, ``policy`` (the guided policy's first
            row, e.g. ``SNN(15)``: one line each; absent: one policy) and ``cost``,
            ``crash_rate`` (of the samples), ``kl``, ``kl_bound`` and ``policy_crash_rate``
            (of the policy's test rollouts); ``None`` where an iteration has no value (the
            first has no C-step).
    """
    # matplotlib (and torch, which snnpc.runfolder loads) only when reporting
    from matplotlib.figure import Figure

    from snnpc.runfolder import write_atomic

    policies = list(dict.fromkeys(row.get("policy", "") for row in rows))

    def series(policy: str, key: str) -> tuple[list[int], list[float]]:
        pairs = [(row["iteration"], row[key]) for row in rows
                 if row.get("policy", "") == policy and row.get(key) is not None]
        return [i for i, _ in pairs], [float(v) for _, v in pairs]

    fig = Figure(figsize=(10, 3.4))
    cost_ax, crash_ax, kl_ax = fig.subplots(1, 3)
    for n, policy in enumerate(policies):
        color = f"C{n}"
        label = f"{policy} " if policy else ""
        cost_ax.plot(*series(policy, "cost"), "o-", color=color, label=policy or None)
        crash_ax.plot(*series(policy, "crash_rate"), "o-", color=color,
                      label=f"{label}samples")
        crash_ax.plot(*series(policy, "policy_crash_rate"), "s--", color=color,
                      label=f"{label}policy (test)")
        kl_ax.plot(*series(policy, "kl"), "o-", color=color, label=f"{label}KL(p || pi_lin)")
        kl_ax.plot(*series(policy, "kl_bound"), ":", color=color, label=f"{label}bound")
    cost_ax.set(xlabel="iteration", ylabel="mean total cost of the samples",
                title="trajectory cost")
    crash_ax.set(xlabel="iteration", ylabel="crash rate", ylim=(-0.05, 1.05),
                 title="crashes")
    kl_ax.set(xlabel="iteration", ylabel="nats per trajectory", title="C-step KL")
    for ax in (cost_ax, crash_ax, kl_ax):
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6)
        ax.set_xticks(sorted({row["iteration"] for row in rows}))
        ax.tick_params(labelsize=7)
    fig.suptitle("mirror-descent guided policy search, per iteration (means over seeds)",
                 fontsize=9)
    fig.tight_layout()
    write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))


def iterations_markdown(rows: Sequence[dict[str, Any]]) -> str:
    """The per-iteration table (markdown) of :func:`plot_iterations`'s rows.

    A row's ``sampling`` (``"policy"`` or ``"controllers"``) says what its samples came
    from; the header says so when all agree.
    """

    def cell(value: Any, fmt: str) -> str:
        return "-" if value is None or (isinstance(value, float) and not math.isfinite(value)
                                        ) else format(value, fmt)

    modes = {row["sampling"] for row in rows if row.get("sampling") is not None}
    source = {"policy": "the global policy from each condition's start (on-policy; each "
                        "sample assigned to the local controller of the side it passed)",
              "controllers": "the local controllers"}
    sampled = source[modes.pop()] if len(modes) == 1 else "the local controllers or the policy"
    lines = ["## Guided policy search, per iteration", "",
             f"Iteration 1 is the supervised phase on the demonstrations; each later one samples "
             f"{sampled}, runs the C-step (KL to the policy's followed component within the "
             f"bound) and fits the policy to the new controllers' actions at the samples' "
             f"states. Sample cost and crash rate are of that iteration's samples; KL in nats "
             f"per trajectory, means over controllers and seeds.", "",
             "| iteration | policy | sample cost | sample %crash | KL | KL bound | eta "
             "| step multiplier | policy %crash | policy side entropy |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        crash = row.get("crash_rate")
        policy_crash = row.get("policy_crash_rate")
        lines.append(
            f"| {row['iteration']} | {row['method']} | {cell(row.get('cost'), '.1f')} "
            f"| {cell(None if crash is None else 100 * crash, '.1f')} "
            f"| {cell(row.get('kl'), '.2f')} | {cell(row.get('kl_bound'), '.2f')} "
            f"| {cell(row.get('eta'), '.3g')} | {cell(row.get('step_multiplier'), '.3g')} "
            f"| {cell(None if policy_crash is None else 100 * policy_crash, '.1f')} "
            f"| {cell(row.get('policy_side_entropy'), '.2f')} |")
    return "\n".join(lines) + "\n"
