"""The file format of :class:`~gps.DemoDataset`: a versioned, compressed ``.npz`` archive.

File format ``snnpc.DemoDataset`` version 3: a compressed NumPy ``.npz`` archive (loaded with
``allow_pickle=False``) with these members, ``N`` trajectories, ``S = sum_i T_i`` steps:

- ``header``: 0-d unicode array, a JSON object with ``format`` (``"snnpc.DemoDataset"``),
  ``version`` (3), ``num_trajectories`` (N), ``modes`` (a list of N integers in ``[-1, K)``),
  ``mode_names`` (a list of K distinct non-empty strings, K >= 0), ``crash_reasons`` (a list of
  N strings or nulls) and ``metadata`` (any JSON object: env id and kwargs, seeds, cost weights,
  ...).
- ``lengths`` ``(N,)`` int64, ``condition_ids`` ``(N,)`` int64, ``success`` ``(N,)`` bool.
- ``observations`` ``(S, obs_dim)``, ``actions`` ``(S, m)``, ``action_means`` ``(S, m)``,
  ``action_covariances`` ``(S, m, m)``: float64, trajectory ``i`` in rows
  ``o_i : o_i + T_i`` with ``o_i = sum_{j<i} T_j``.
- ``states`` ``(S + N, n)`` float64, trajectory ``i`` in rows ``o_i + i : o_i + i + T_i + 1``.
- the outcomes, either all four members or none: ``rewards`` ``(S,)`` float64 (rows as the
  observations'), ``final_observations`` ``(N, obs_dim)`` float64, ``terminated`` ``(N,)`` bool
  and ``truncated`` ``(N,)`` bool.

Versions 1 and 2 still load; a save writes version 3. Their header holds ``sides`` (a list of N
``"left"``, ``"right"`` or null) in place of ``modes`` and ``mode_names``: they load as modes 0,
1 and -1 with ``mode_names`` ``("left", "right")`` (`LEGACY_MODE_NAMES`). Version 2 has the
members of version 3; version 1, the format before the outcomes, has none of the four outcome
members, and its datasets have no outcomes (``has_outcomes`` is False, ``rewards``,
``final_observations``, ``terminated`` and ``truncated`` are ``None``).

Files are written atomically (a temporary file ``.NAME.RANDOM.tmp`` in the same folder, then
``os.replace``), so an interrupted save leaves either the old file or none, never a partial one
under the final name. They get the permissions a plain ``open`` gives (``0o666`` less the
umask). A save that fails removes its temporary file; a killed one cannot, and the next
successful save of the same path removes every leftover ``.NAME.*.tmp`` of it.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import zipfile
import zlib
from typing import Any

import numpy as np

FORMAT_NAME = "snnpc.DemoDataset"
FORMAT_VERSION = 3
READABLE_VERSIONS = (1, 2, 3)
NO_MODE = -1
#: The mode names of a version 1 or 2 file, whose ``sides`` load as the modes 0, 1 (and -1).
LEGACY_MODE_NAMES = ("left", "right")
STEP_ARRAYS = ("observations", "actions", "action_means", "action_covariances")
_MEMBERS = frozenset({"header", "lengths", "condition_ids", "success", "states", *STEP_ARRAYS})
OUTCOMES = ("rewards", "final_observations", "terminated", "truncated")
_OUTCOME_MEMBERS = frozenset(OUTCOMES)
_COMMON_HEADER_KEYS = frozenset({"format", "version", "num_trajectories", "crash_reasons",
                                 "metadata"})
_HEADER_KEYS = _COMMON_HEADER_KEYS | {"modes", "mode_names"}
_LEGACY_HEADER_KEYS = _COMMON_HEADER_KEYS | {"sides"}  # versions 1 and 2


class DatasetFormatError(ValueError):
    """A dataset file is corrupt, truncated, of another format or version, or breaks the schema."""


def _remove_leftover_temporaries(directory: str, name: str) -> None:
    """Remove the temporary files ``.NAME.*.tmp`` that killed saves of ``NAME`` left behind.

    Best effort: the save itself has succeeded, so a leftover that cannot be removed (another
    process removed it first, no permission) is left as it is.
    """
    # The random part has no dot (hex here, [a-z0-9_] from the tempfile names used before), so
    # the temporaries of another file "NAME.x" are not matched.
    pattern = re.compile(rf"\.{re.escape(name)}\.[a-z0-9_]+\.tmp")
    for entry in os.listdir(directory):
        if pattern.fullmatch(entry):
            with contextlib.suppress(OSError):
                os.unlink(os.path.join(directory, entry))


def write_archive(path: str, members: dict[str, np.ndarray]) -> None:
    """Write ``members`` as a compressed ``.npz`` at ``path``, atomically.

    Missing folders are created; see the module docstring for the temporary file, the
    permissions and the removal of leftovers.
    """
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    name = os.path.basename(path)
    temporary = os.path.join(directory, f".{name}.{os.urandom(8).hex()}.tmp")
    # os.open with mode 0o666 lets the kernel apply the umask, as a plain open does
    # (tempfile's files are private, 0o600), without changing the process's umask.
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    handle = os.fdopen(os.open(temporary, flags, 0o666), "wb")
    try:
        with handle:
            # allow_pickle spelled out (its default) so that mypy does not match the
            # ``**members`` arrays against that bool parameter.
            np.savez_compressed(handle, allow_pickle=True, **members)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    except BaseException:
        if os.path.exists(temporary):
            os.unlink(temporary)
        raise
    _remove_leftover_temporaries(directory, name)


def read_archive(path: str) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The checked header and the other members of the dataset file at ``path``.

    Raises:
        FileNotFoundError: nothing at ``path``.
        OSError: ``path`` cannot be opened for reading.
        DatasetFormatError: the file is truncated or corrupt, not a ``snnpc.DemoDataset``, of
            an unsupported version, or its header or members break the schema.
    """
    try:
        handle = open(path, "rb")
    except FileNotFoundError:
        raise FileNotFoundError(f"no dataset file at {path!r}") from None
    with handle:
        try:
            archive = np.load(handle, allow_pickle=False)
            if not isinstance(archive, np.lib.npyio.NpzFile):
                raise DatasetFormatError(f"{path!r} is a single .npy array, not a "
                                         f"{FORMAT_NAME} archive")
            with archive:
                header = read_header(archive, path)
                members = {name: archive[name] for name in archive.files
                           if name != "header"}
        except DatasetFormatError:
            raise
        # The file is open, so an OSError here comes from its content (zipfile seeking to
        # a corrupt offset); RuntimeError covers zipfile's "is encrypted" and its subclass
        # NotImplementedError "compression method is not supported" of a flipped flag bit.
        except (OSError, EOFError, ValueError, KeyError, RuntimeError, zipfile.BadZipFile,
                zlib.error) as error:
            raise DatasetFormatError(f"{path!r} is truncated, corrupt or not a "
                                     f"{FORMAT_NAME} file: {error}") from error
    return header, members


def read_header(archive: np.lib.npyio.NpzFile, path: str) -> dict[str, Any]:
    """The checked header of an open archive (its members checked against its version)."""
    if "header" not in archive.files:
        raise DatasetFormatError(f"{path!r} has no header: not a {FORMAT_NAME} file")
    raw = archive["header"]
    try:
        header = json.loads(str(raw[()])) if raw.ndim == 0 else None
    except json.JSONDecodeError:
        header = None
    if not isinstance(header, dict) or header.get("format") != FORMAT_NAME:
        raise DatasetFormatError(f"{path!r} is not a {FORMAT_NAME} file")
    version = header.get("version")
    # bool is an int: True must not pass for version 1.
    if type(version) is not int or version not in READABLE_VERSIONS:
        raise DatasetFormatError(f"{path!r} has {FORMAT_NAME} format version {version!r}; "
                                 f"this code reads versions "
                                 f"{', '.join(map(str, READABLE_VERSIONS))}")
    allowed = ([_MEMBERS] if version == 1
               else [_MEMBERS, _MEMBERS | _OUTCOME_MEMBERS])
    keys = _HEADER_KEYS if version == 3 else _LEGACY_HEADER_KEYS
    if set(header) != keys or set(archive.files) not in allowed:
        expected = " or ".join(str(sorted(members)) for members in allowed)
        raise DatasetFormatError(
            f"{path!r} breaks the {FORMAT_NAME} v{version} schema: header keys "
            f"{sorted(header)} (expected {sorted(keys)}), members "
            f"{sorted(archive.files)} (expected {expected})")
    return header



def dataset_arguments(header: dict[str, Any], members: dict[str, np.ndarray]) -> dict[str, Any]:
    """The keyword arguments of ``DemoDataset`` from a checked header and its members.

    Raises:
        ValueError: the members or the header break the schema.
    """
    lengths = members["lengths"]
    count = header["num_trajectories"]
    if (lengths.ndim != 1 or not np.issubdtype(lengths.dtype, np.integer)
            or lengths.shape[0] != count or np.any(lengths < 1)):
        raise ValueError(f"lengths must be {count} positive integers, got dtype "
                         f"{lengths.dtype}, shape {lengths.shape}")
    per_trajectory_keys = ("modes", "crash_reasons") if "modes" in header else (
        "sides", "crash_reasons")
    for name in per_trajectory_keys:
        if not isinstance(header[name], list) or len(header[name]) != count:
            raise ValueError(f"header {name} must be a list of {count} entries")
    if "modes" in header:
        if not isinstance(header["mode_names"], list):
            raise ValueError(f"header mode_names must be a list of strings, got "
                             f"{header['mode_names']!r}")
        modes, mode_names = header["modes"], tuple(header["mode_names"])
    else:
        modes, mode_names = legacy_modes(header["sides"]), LEGACY_MODE_NAMES
    total = int(lengths.sum())
    for name in STEP_ARRAYS:
        if members[name].shape[:1] != (total,) or members[name].dtype != np.float64:
            raise ValueError(f"{name} must be float64 with {total} rows, got "
                             f"{members[name].dtype} {members[name].shape}")
    if members["states"].shape[:1] != (total + count,):
        raise ValueError(f"states must have {total + count} rows, got "
                         f"{members['states'].shape}")
    step_bounds = np.cumsum(lengths)[:-1]
    state_bounds = step_bounds + np.arange(1, count)
    per_trajectory: dict[str, Any] = {name: np.split(members[name], step_bounds)
                                      for name in STEP_ARRAYS}
    outcomes: dict[str, Any] = {}
    if "rewards" in members:
        for name, rows in (("rewards", total), ("final_observations", count)):
            if members[name].shape[:1] != (rows,) or members[name].dtype != np.float64:
                raise ValueError(f"{name} must be float64 with {rows} rows, got "
                                 f"{members[name].dtype} {members[name].shape}")
        outcomes = {"rewards": np.split(members["rewards"], step_bounds),
                    **{name: members[name]
                       for name in ("final_observations", "terminated", "truncated")}}
    return dict(**per_trajectory, states=np.split(members["states"], state_bounds),
                condition_ids=members["condition_ids"], success=members["success"],
                modes=modes, mode_names=mode_names, crash_reasons=header["crash_reasons"],
                metadata=header["metadata"], **outcomes)

def legacy_modes(sides: list[Any]) -> list[int]:
    """A version 1 or 2 header's ``sides`` as modes of `LEGACY_MODE_NAMES`, ``(N,)``."""
    modes = []
    for i, side in enumerate(sides):
        if side is not None and side not in LEGACY_MODE_NAMES:
            raise ValueError(f"sides[{i}] must be 'left', 'right' or null, got {side!r}")
        modes.append(NO_MODE if side is None else LEGACY_MODE_NAMES.index(side))
    return modes

