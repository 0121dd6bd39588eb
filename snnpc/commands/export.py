"""Export demonstrations to another format: snnpc export minari DATASET_ID.

minari writes a gps.DemoDataset file (--demos FILE, or --run FOLDER for a run folder's
checksummed demos.npz) as the Minari dataset DATASET_ID, e.g. quadrotor/ilqg-v0: observations
with the final one, actions, rewards, terminations, truncations, and in infos the states and the
controllers' action means and covariances; recover_environment() rebuilds the env it was
collected in. Minari keeps it under $MINARI_DATASETS_PATH (default ~/.minari/datasets). An
existing dataset of that id is kept unless --force is given.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gps import DatasetFormatError, DemoDataset
from snnpc.runfolder import ArtifactError, has_artifact

DEMOS_FILE = "demos.npz"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The formats of ``snnpc export`` (one: ``minari``) and their options."""
    formats = parser.add_subparsers(dest="format", required=True, metavar="FORMAT")
    minari = formats.add_parser(
        "minari", help="a Minari dataset, for offline RL", description=__doc__)
    minari.add_argument("dataset_id", metavar="DATASET_ID",
                        help="Minari dataset id, (namespace/)name-vN, e.g. quadrotor/ilqg-v0")
    source = minari.add_mutually_exclusive_group(required=True)
    source.add_argument("--demos", type=Path, metavar="FILE",
                        help="a gps.DemoDataset file (.npz)")
    # dest: args.run is the subcommand's run function (snnpc.cli).
    source.add_argument("--run", type=Path, metavar="FOLDER", dest="run_folder",
                        help=f"a run folder of snnpc reproduce: its {DEMOS_FILE}")
    minari.add_argument("--force", action="store_true",
                        help="replace an existing Minari dataset of that id")
    minari.add_argument("--author", help="author, for the dataset's metadata")
    minari.add_argument("--author-email", help="author's contact, for the dataset's metadata")
    minari.add_argument("--code-permalink",
                        help="link to the versioned code, for the dataset's metadata")
    minari.add_argument("--description", help="description (default: one naming the env, the "
                                              "counts and the infos)")


def _demos_file(args: argparse.Namespace) -> Path:
    """The dataset file to export: ``--demos``, or the run folder's checksummed demos.npz.

    Raises:
        ArtifactError: ``--run``'s demos.npz is missing, or differs from what the run wrote.
    """
    if args.demos is not None:
        return Path(args.demos)
    run = Path(args.run_folder)
    path = run / DEMOS_FILE
    if not has_artifact(run, path):
        raise ArtifactError(f"{run} has no {DEMOS_FILE}: not a run folder, or its "
                            f"demonstrations were never collected")
    return path


def run(args: argparse.Namespace) -> int:
    """``snnpc export minari``: load the demonstrations, write them as a Minari dataset.

    The exit status is 0; 1 when the dataset id exists (without ``--force``); 2, with one
    line on stderr, when Minari is not installed, the id is malformed, the file is missing,
    corrupt, of format version 1 (recollect it) or names no env that matches it, or the
    Minari dataset cannot be written. A run folder's demos.npz that is missing or corrupt
    raises an `ArtifactError`, which `snnpc.cli.main` reports as one line with status 2.
    """
    try:
        from snnpc.minari_export import MinariExportError, export_minari, minari_dataset_path
    except ImportError as error:
        print(f"snnpc export minari: needs Minari ({error}); install it with "
              f"pip install 'snnpc[minari]'", file=sys.stderr)
        return 2
    try:
        target = minari_dataset_path(args.dataset_id)
    except (ValueError, OSError) as error:  # a malformed id; a datasets root it cannot make
        print(f"snnpc export minari: {error}", file=sys.stderr)
        return 2
    path = _demos_file(args)
    try:
        demos = DemoDataset.load(path)  # its errors name the file
    except (OSError, DatasetFormatError) as error:
        print(f"snnpc export minari: {error}", file=sys.stderr)
        return 2
    try:
        dataset = export_minari(demos, args.dataset_id, force=args.force, author=args.author,
                                author_email=args.author_email,
                                code_permalink=args.code_permalink, description=args.description)
    except FileExistsError as error:
        print(f"snnpc export minari: {error}", file=sys.stderr)
        return 1
    except MinariExportError as error:
        print(f"snnpc export minari: {path}: {error}", file=sys.stderr)
        return 2
    except OSError as error:
        print(f"snnpc export minari: cannot write the Minari dataset to {target}: {error}",
              file=sys.stderr)
        return 2
    print(f"wrote Minari dataset {args.dataset_id} ({dataset.total_episodes} episodes, "
          f"{dataset.total_steps} steps) from {path} to {target}")
    return 0
