"""A saved policy that knows the env it was trained for.

A policy trained on velocity-mode demonstrations flies nonsense in rotor mode, and nothing in
its spaces tells them apart (every action mode is a ``Box(-1, 1, (4,))``). So every policy
this project writes (`save_policy`, the models of a ``snnpc reproduce`` or ``snnpc
benchmark`` run, the examples) has a sidecar ``<file>.env.json``: the env id and keyword
arguments of its training data, and the class to load it with. Loading takes the record,
and refuses env settings or an env whose spaces differ from it, naming the difference:

    policy, env_id, env_kwargs = load_policy("runs/reproduce/models/seed0/SNN(15).pt")
    env = gym.make(env_id, **env_kwargs)
    evaluate_policy(policy, env)   # SB3's; any SB3 policy of a run (not the bare MDN)
"""

from __future__ import annotations

import importlib
import json
import os
from pathlib import Path
from typing import Any

import gymnasium as gym
from torch import nn

from snn_policy.io import write_atomic

ENV_SUFFIX = ".env.json"
# Env settings that change how an env is shown, not how it flies: an env asked for with any
# of them is not refused.
DISPLAY_KWARGS = ("render_mode", "render_size")
# Packages whose classes a record may name (a record is data, not code to import at will).
LOADABLE_PACKAGES = ("snn_policy.", "stable_baselines3.")


class PolicyEnvError(ValueError):
    """A policy's env record is missing, malformed, or differs from the env asked for."""


def env_record_path(policy_path: str | os.PathLike[str]) -> Path:
    """The sidecar file of the policy saved at ``policy_path``: ``<policy_path>.env.json``."""
    return Path(f"{os.fspath(policy_path)}{ENV_SUFFIX}")


def env_record_text(model: nn.Module, metadata: dict[str, Any]) -> str:
    """The env record of ``model`` trained on data with ``metadata``, as the sidecar's text.

    Args:
        model: the saved model (its class is recorded, to load it with).
        metadata: the training data's metadata, with ``env_id`` and ``env_kwargs`` (as
            ``gps.DemoDataset.metadata`` from ``collect_demonstrations`` has them).

    Raises:
        PolicyEnvError: ``metadata`` has no ``env_id`` or its ``env_kwargs`` is not a dict.
    """
    env_id, env_kwargs = metadata.get("env_id"), metadata.get("env_kwargs", {})
    if not isinstance(env_id, str) or not isinstance(env_kwargs, dict):
        raise PolicyEnvError("the training data's metadata must hold 'env_id' (a str) and "
                             f"'env_kwargs' (a dict), got {env_id!r} and {env_kwargs!r}")
    cls = type(model)
    record = {"env_id": env_id, "env_kwargs": env_kwargs,
              "policy_class": f"{cls.__module__}.{cls.__qualname__}"}
    return json.dumps(record, indent=2, sort_keys=True) + "\n"


def save_policy(policy: nn.Module, path: str | os.PathLike[str],
                metadata: dict[str, Any]) -> None:
    """Save ``policy`` (its own ``save``: SB3's format for policies) and its env record.

    Both are written atomically, the policy first.

    Args:
        policy: any SB3 policy (``SNNPolicy``, ``RecurrentSNNPolicy``, ...) or `snn_policy`
            network with ``save``.
        path: the policy file; the record goes to :func:`env_record_path` of it.
        metadata: as `env_record_text` takes it.

    Raises:
        PolicyEnvError: ``metadata`` has no ``env_id`` or its ``env_kwargs`` is not a dict
            (nothing is written).
    """
    text = env_record_text(policy, metadata)

    def write_record(tmp: str) -> None:
        Path(tmp).write_text(text)

    write_atomic(path, lambda tmp: policy.save(tmp))  # type: ignore[operator]
    write_atomic(env_record_path(path), write_record)


def read_env_record(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The env record of the policy file ``path``: ``env_id``, ``env_kwargs``, ``policy_class``.

    Records written before the class was recorded name ``snn_policy.policy.SNNPolicy``.

    Raises:
        FileNotFoundError: there is no policy file ``path``.
        PolicyEnvError: the record is missing or malformed.
    """
    if not Path(path).is_file():
        raise FileNotFoundError(f"no policy file {path}")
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
    record.setdefault("policy_class", "snn_policy.policy.SNNPolicy")
    return record


def _policy_class(name: Any, record_path: Path) -> type[nn.Module]:
    """The class a record names, imported from the packages a record may name."""
    if not isinstance(name, str) or not name.startswith(LOADABLE_PACKAGES):
        raise PolicyEnvError(f"{record_path} names the class {name!r}; a policy loads only "
                             f"as a class of {', '.join(p[:-1] for p in LOADABLE_PACKAGES)}")
    module_name, _, class_name = name.rpartition(".")
    try:
        cls = getattr(importlib.import_module(module_name), class_name)
    except (ImportError, AttributeError):
        raise PolicyEnvError(f"{record_path} names the class {name}, which this version of "
                             "snnpc does not have") from None
    if not (isinstance(cls, type) and issubclass(cls, nn.Module) and hasattr(cls, "load")):
        raise PolicyEnvError(f"{record_path} names {name}, which is not a savable policy")
    return cls


def load_policy(path: str | os.PathLike[str], policy_class: type[nn.Module] | None = None,
                env_kwargs: dict[str, Any] | None = None, env: gym.Env | None = None
                ) -> tuple[Any, str, dict[str, Any]]:
    """Load a policy saved with its env record, with the env it was trained for.

    Args:
        path: the policy file (`save_policy`'s, or a model of a run folder).
        policy_class: the class to load with (default: the one the record names).
        env_kwargs: env settings the caller wants; any that differs from the record is
            refused, but for `DISPLAY_KWARGS` (None: take the record's).
        env: an env the caller means to fly the policy in; refused unless it is the
            recorded env id, with the recorded settings, and has the policy's spaces.

    Returns:
        The policy (on the CPU), the env id and the env kwargs to ``gym.make`` with.

    Raises:
        FileNotFoundError: there is no policy file ``path``.
        PolicyEnvError: the record is missing or malformed, or ``env_kwargs`` or ``env``
            contradicts it.
    """
    record = read_env_record(path)
    recorded: dict[str, Any] = record["env_kwargs"]
    asked = dict(env_kwargs or {})
    if env is not None:
        _check_env_id(path, record["env_id"], env)
        asked.update(env.spec.kwargs if env.spec is not None else {})
    clashes = {key: (recorded.get(key), value) for key, value in asked.items()
               if recorded.get(key) != value and key not in DISPLAY_KWARGS}
    if clashes:
        described = ", ".join(f"{key}={value!r} (trained with "
                              f"{'the default' if had is None else repr(had)})"
                              for key, (had, value) in sorted(clashes.items()))
        raise PolicyEnvError(f"{path} was trained for {record['env_id']} with other settings: "
                             f"{described}; evaluate it in the env it was trained for")
    cls = policy_class or _policy_class(record["policy_class"], env_record_path(path))
    policy = cls.load(os.fspath(path), device="cpu")  # type: ignore[attr-defined]
    if env is not None:
        check_spaces(policy, env, path)
    return policy, record["env_id"], recorded


def _check_env_id(path: str | os.PathLike[str], env_id: str, env: gym.Env) -> None:
    made_as = env.spec.id if env.spec is not None else None
    if made_as != env_id:
        raise PolicyEnvError(f"{path} was trained for {env_id}, not for "
                             f"{made_as or 'an env made without gym.make'}")


def check_spaces(policy: Any, env: gym.Env, path: str | os.PathLike[str] = "the policy"
                 ) -> None:
    """Refuse ``env`` unless its observation and action spaces are the policy's.

    Bare networks (no spaces) are checked by their input and output sizes.

    Raises:
        PolicyEnvError: naming the space that differs.
    """
    observation_space, action_space = env.observation_space, env.action_space
    if hasattr(policy, "observation_space"):
        pairs = [("observation space", policy.observation_space, observation_space),
                 ("action space", policy.action_space, action_space)]
        for what, own, theirs in pairs:
            if own != theirs:
                raise PolicyEnvError(f"{path} was trained with the {what} {own}; the env has "
                                     f"{theirs}")
        return
    sizes = [("observation size", getattr(policy, "input_dim", None), observation_space.shape),
             ("action size", getattr(policy, "output_dim", None), action_space.shape)]
    for what, own, shape in sizes:
        if own is not None and (shape is None or (int(own),) != tuple(shape)):
            raise PolicyEnvError(f"{path} was trained with the {what} {own}; the env's space "
                                 f"has shape {shape}")
