"""A saved policy that knows the env it was trained for.

A policy trained on velocity-mode demonstrations flies nonsense in rotor mode, and nothing in
its spaces tells them apart (every action mode is a ``Box(-1, 1, (4,))``). So a policy is saved
with a sidecar ``<file>.env.json`` holding the env id and keyword arguments of its training
data, and an evaluation or fine-tuning script builds its env from that record, refusing any
other env settings.

    save_policy(policy, "runs/policies/snn_policy.pt", dataset.metadata)
    policy, env_id, env_kwargs = load_policy("runs/policies/snn_policy.pt")
    env = gym.make(env_id, **env_kwargs)
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from stable_baselines3.common.policies import BasePolicy

from snn_policy.io import write_atomic

ENV_SUFFIX = ".env.json"


class PolicyEnvError(ValueError):
    """A policy's env record is missing, malformed, or differs from the env asked for."""


def env_record_path(policy_path: str | os.PathLike[str]) -> Path:
    """The sidecar file of the policy saved at ``policy_path``: ``<policy_path>.env.json``."""
    return Path(f"{os.fspath(policy_path)}{ENV_SUFFIX}")


def save_policy(policy: BasePolicy, path: str | os.PathLike[str],
                metadata: dict[str, Any]) -> None:
    """Save ``policy`` (SB3's format) and its env record, both atomically.

    Args:
        policy: any SB3 policy with ``save`` (``SNNPolicy``, ``RecurrentSNNPolicy``, ...).
        path: the policy file; the record goes to :func:`env_record_path` of it.
        metadata: the training data's metadata, with ``env_id`` and ``env_kwargs`` (as
            ``gps.DemoDataset.metadata`` from ``collect_demonstrations`` has them).

    Raises:
        PolicyEnvError: ``metadata`` has no ``env_id`` or its ``env_kwargs`` is not a dict.
    """
    env_id, env_kwargs = metadata.get("env_id"), metadata.get("env_kwargs", {})
    if not isinstance(env_id, str) or not isinstance(env_kwargs, dict):
        raise PolicyEnvError("the training data's metadata must hold 'env_id' (a str) and "
                             f"'env_kwargs' (a dict), got {env_id!r} and {env_kwargs!r}")
    text = json.dumps({"env_id": env_id, "env_kwargs": env_kwargs}, indent=2, sort_keys=True)

    def write_record(tmp: str) -> None:
        Path(tmp).write_text(text + "\n")

    write_atomic(path, lambda tmp: policy.save(tmp))
    write_atomic(env_record_path(path), write_record)


def load_policy(path: str | os.PathLike[str], policy_class: type[BasePolicy] | None = None,
                env_kwargs: dict[str, Any] | None = None
                ) -> tuple[BasePolicy, str, dict[str, Any]]:
    """Load a policy saved by :func:`save_policy`, with the env it was trained for.

    Args:
        path: the policy file.
        policy_class: the class to load with (default: ``snn_policy.SNNPolicy``).
        env_kwargs: env settings the caller wants; any that differs from the record is
            refused (None: take the record's).

    Returns:
        The policy (on the CPU), the env id and the env kwargs to ``gym.make`` with.

    Raises:
        PolicyEnvError: the record is missing or malformed, or ``env_kwargs`` contradicts it.
    """
    if policy_class is None:
        from snn_policy import SNNPolicy

        policy_class = SNNPolicy
    record_path = env_record_path(path)
    try:
        record = json.loads(record_path.read_text())
    except FileNotFoundError:
        raise PolicyEnvError(
            f"{path} has no env record {record_path}: the env it was trained for is unknown; "
            "save it with snnpc.policy_files.save_policy (examples/train_snn_policy.py does)"
        ) from None
    except ValueError as error:
        raise PolicyEnvError(f"{record_path} is malformed ({error})") from None
    if not (isinstance(record, dict) and isinstance(record.get("env_id"), str)
            and isinstance(record.get("env_kwargs"), dict)):
        raise PolicyEnvError(f"{record_path} must hold 'env_id' and 'env_kwargs'")
    recorded: dict[str, Any] = record["env_kwargs"]
    clashes = {key: (recorded.get(key), value) for key, value in (env_kwargs or {}).items()
               if recorded.get(key) != value}
    if clashes:
        described = ", ".join(f"{key}={asked!r} (trained with "
                              f"{'the default' if had is None else repr(had)})"
                              for key, (had, asked) in sorted(clashes.items()))
        raise PolicyEnvError(f"{path} was trained for {record['env_id']} with other settings: "
                             f"{described}; evaluate it in the env it was trained for")
    policy = policy_class.load(os.fspath(path), device="cpu")
    return policy, record["env_id"], recorded
