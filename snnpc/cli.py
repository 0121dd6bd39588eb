"""The ``snnpc`` command line: one subcommand per pipeline stage.

Each subcommand lives in its own module exposing ``add_arguments(parser)`` and ``run(args)``.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from snnpc.runfolder import RunFolderError
from snnpc.threads import DEFAULT_TORCH_THREADS, set_torch_threads

# subcommand name -> (module, one-line help)
SUBCOMMANDS = {
    "demos": ("snnpc.commands.demos", "collect iLQG demonstrations in the PyBullet env"),
    "reproduce": ("snnpc.commands.reproduce", "reproduce the paper's Table 1 end to end"),
    "benchmark": ("snnpc.commands.benchmark", "run a task x method x seed grid"),
    "export": ("snnpc.commands.export", "export demonstrations (as a Minari dataset)"),
}


def build_parser() -> argparse.ArgumentParser:
    """Build the ``snnpc`` argument parser, one subcommand per entry of ``SUBCOMMANDS``.

    Each subcommand's module adds its options (``add_arguments``) and its ``run`` becomes the
    parsed namespace's ``run``; the module docstring is the subcommand's description.
    """
    parser = argparse.ArgumentParser(
        prog="snnpc", description="Stochastic neural network control policies."
    )
    parser.add_argument("--torch-threads", type=int, default=DEFAULT_TORCH_THREADS,
                        metavar="N", help="torch's threads in this process; the networks are "
                        "small, and one thread is the fastest (%(default)s). The runs of "
                        "reproduce and benchmark train and fly on one thread whatever it says, "
                        "so that their results do not depend on it")
    subparsers = parser.add_subparsers(dest="command", required=True)
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        module = importlib.import_module(module_name)
        sub = subparsers.add_parser(name, help=help_text, description=module.__doc__)
        module.add_arguments(sub)
        sub.set_defaults(run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Parse ``argv`` (default: ``sys.argv[1:]``), run its subcommand, return the exit status.

    A fault of the output folder or of a cached file (a `RunFolderError`: not writable, not a
    run folder, locked by another run, corrupt) is an ordinary fault, not a bug: it is reported
    as one line on stderr, its message naming the file and what to do, with exit status 2.
    An interrupt (Ctrl-C) is reported as one line saying what was kept, with status 130.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.torch_threads < 1:
        parser.error(f"--torch-threads must be >= 1, got {args.torch_threads}")
    set_torch_threads(args.torch_threads)
    try:
        return int(args.run(args) or 0)
    except RunFolderError as error:
        print(f"snnpc {args.command}: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\nsnnpc {args.command}: interrupted; {interrupted_note(args)}", file=sys.stderr)
        return 130


def interrupted_note(args: argparse.Namespace) -> str:
    """What an interrupted subcommand kept, and how to go on."""
    if args.command in ("reproduce", "benchmark"):
        return (f"{args.out} keeps every stage that finished (checksummed); run the same "
                "command again to resume from there")
    return "nothing was written; run the command again to start over"


if __name__ == "__main__":
    sys.exit(main())
