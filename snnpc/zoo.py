"""Run an RL Baselines3 Zoo script with ``QuadrotorObstacle-v0`` registered.

The Zoo's ``train`` and ``enjoy`` take ``--gym-packages quadrotor_gym`` to register the env,
but ``record_video`` (and the other scripts) have no such option and fail with
``KeyError: 'QuadrotorObstacle-v0'``. This module imports :mod:`quadrotor_gym` first, then runs
the Zoo script with the remaining arguments, exactly as ``python -m rl_zoo3.<script>`` would:

    python -m snnpc.zoo record_video --algo ppo --env QuadrotorObstacle-v0 -f runs/zoo -n 300

Needs the ``zoo`` extra (``pip install "snnpc[zoo]"``; videos also need ``snnpc[video]``).
"""

from __future__ import annotations

import runpy
import sys

import quadrotor_gym  # noqa: F401 (registers QuadrotorObstacle-v0)

SCRIPTS = ("train", "enjoy", "record_video", "record_training", "plots.all_plots")


def main(argv: list[str] | None = None) -> None:
    """Run ``rl_zoo3.<argv[0]>`` as ``__main__`` with ``argv[1:]`` as its arguments.

    Args:
        argv: the script's name (one of :data:`SCRIPTS`) and its arguments (default:
            ``sys.argv[1:]``).

    Raises:
        SystemExit: with status 2 and a usage line for a missing or unknown script; otherwise
            whatever the script exits with.
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] not in SCRIPTS:
        print(f"usage: python -m snnpc.zoo {{{','.join(SCRIPTS)}}} [script arguments]",
              file=sys.stderr)
        raise SystemExit(2)
    script, arguments = argv[0], argv[1:]
    sys.argv = [f"rl_zoo3.{script}", *arguments]
    runpy.run_module(f"rl_zoo3.{script}", run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main()
