"""A run folder: settings written once, locked while in use, every cached file checksummed.

A run folder holds one experiment. Its ``settings.json`` is written when the run starts; a
later run pointed at the same folder resumes it when the settings match, and is refused when
they differ (unless ``force``, which empties the folder first).

While a run uses the folder it holds the exclusive ``flock`` of ``snnpc.lock`` (which names
its pid and host), so a second run into the same folder is refused before it reads, computes
or deletes anything. The kernel drops the lock of a process that dies, so a lock file left
behind by a killed run is simply taken over.

Every cached artifact (demonstrations, models, histories, rollouts) is written atomically
with :func:`write_artifact`, which records its SHA-256 in ``checksums.json`` before the file
takes its place, and is reused only after :func:`has_artifact` has checked it against that
record: a changed, truncated, unreadable or unrecorded file is an `ArtifactError` naming the
file, never silently reused.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import math
import os
import shutil
import socket
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from snn_policy.io import write_atomic

SETTINGS_FILE = "settings.json"
MANIFEST_FILE = "checksums.json"
LOCK_FILE = "snnpc.lock"
_RECOVERY = "delete it to recompute it, or rerun with --force to start the run afresh"


class RunFolderError(RuntimeError):
    """The run folder cannot be used as asked; the message says why and what to do."""


class FolderAccessError(RunFolderError):
    """The output folder is not a folder, or cannot be created, listed or written."""


class RunFolderLockedError(RunFolderError):
    """Another process holds the run folder's lock."""


class ArtifactError(RunFolderError):
    """A file of the run folder is corrupt, unreadable, malformed or has no recorded checksum."""


# -- atomic writes ---------------------------------------------------------------------------


def write_text_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (see :func:`write_atomic`)."""

    def write(tmp: str) -> None:
        Path(tmp).write_text(text)

    write_atomic(path, write)


def write_json_atomic(path: Path, data: Any) -> None:
    """Strict JSON: non-finite floats (an undefined rate, say) are written as null."""
    write_text_atomic(path, _json_text(data))


def _json_text(data: Any) -> str:
    """``data`` as strict, sorted, indented JSON text with a final newline."""
    return json.dumps(_finite(data), indent=2, sort_keys=True, default=_json_default,
                      allow_nan=False) + "\n"


def _finite(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if hasattr(value, "tolist"):
        return _finite(value.tolist())
    return value


def _json_default(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, (set, tuple)):
        return list(value)
    raise TypeError(f"not JSON serializable: {type(value).__name__}")


def check_writable_folder(folder: Path) -> None:
    """Create ``folder`` if missing and make sure a new file can be written into it.

    Called before any work, so that a run that could not save its result fails at once.

    Raises:
        FolderAccessError: ``folder`` cannot be created or written (a file in its place or
            among its parents, no permission, a read-only file system).
    """
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as error:
        raise FolderAccessError(f"cannot write to {folder} ({error.strerror or error}); "
                                "make it writable or choose another --out") from error


# -- checksummed artifacts -------------------------------------------------------------------


def write_artifact(run: Path, path: Path, write: Callable[[str], object]) -> None:
    """Write the cached artifact ``path`` of run folder ``run`` atomically, with its checksum.

    ``write(tmp)`` writes the content to a temporary file (its return value is ignored); its
    SHA-256 is recorded in the run's ``checksums.json`` before the file is moved into place,
    so a file at ``path`` always has its checksum recorded (an interrupted write leaves at
    most a checksum without a file, which the next write of ``path`` replaces).
    """
    key = _manifest_key(run, path)

    def write_and_record(tmp: str) -> None:
        write(tmp)
        _record_checksum(run, key, _sha256(Path(tmp)))

    write_atomic(path, write_and_record)


def write_json_artifact(run: Path, path: Path, data: Any) -> None:
    """Write ``data`` as strict JSON (see :func:`write_json_atomic`) with :func:`write_artifact`."""
    text = _json_text(data)
    write_artifact(run, path, lambda tmp: Path(tmp).write_text(text))


def has_artifact(run: Path, path: Path) -> bool:
    """Whether the cached artifact ``path`` of run folder ``run`` is there to reuse.

    Returns:
        False when there is no file at ``path`` (it is to be computed); True when the file's
        SHA-256 matches the one recorded when it was written.

    Raises:
        ArtifactError: the file differs from what was written (corrupted, truncated, edited),
            cannot be read, or has no recorded checksum.
    """
    try:
        actual = _sha256(path)
    except FileNotFoundError:
        return False
    except OSError as error:  # a folder in its place, no permission, ...
        raise ArtifactError(f"cannot read {path} ({error.strerror or error}); {_RECOVERY}"
                            ) from error
    recorded = _read_manifest(run).get(_manifest_key(run, path))
    if recorded is None:
        raise ArtifactError(f"{path} has no checksum in {run / MANIFEST_FILE} (not written by "
                            f"this run); {_RECOVERY}")
    if actual != recorded:
        raise ArtifactError(f"{path} is corrupt: its SHA-256 differs from the one recorded when "
                            f"it was written; {_RECOVERY}")
    return True


def _sha256(path: Path) -> str:
    """The hex SHA-256 of the file at ``path``, read in blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as file:
        for block in iter(lambda: file.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _manifest_key(run: Path, path: Path) -> str:
    """``path`` relative to ``run``, with forward slashes: its entry in ``checksums.json``.

    Raises:
        ValueError: ``path`` is not inside ``run``.
    """
    return Path(path).relative_to(run).as_posix()


def _read_manifest(run: Path) -> dict[str, str]:
    """The recorded checksums of ``run`` by :func:`_manifest_key` ({} before the first write).

    Raises:
        ArtifactError: ``checksums.json`` cannot be read or is malformed.
    """
    path = run / MANIFEST_FILE
    if not path.exists():
        return {}
    checksums = _read_json(path).get("sha256")
    if not (isinstance(checksums, dict)
            and all(isinstance(v, str) for v in checksums.values())):
        raise ArtifactError(f"{path} is malformed (no 'sha256' table of checksums); the cached "
                            "files cannot be verified: rerun with --force to start the run afresh")
    return checksums


def _record_checksum(run: Path, key: str, digest: str) -> None:
    """Record ``digest`` as the SHA-256 of artifact ``key`` in ``run``'s ``checksums.json``."""
    checksums = _read_manifest(run)
    checksums[key] = digest
    write_json_atomic(run / MANIFEST_FILE, {"sha256": checksums})


def _read_json(path: Path) -> Any:
    """The JSON object in the run-folder file ``path``.

    Raises:
        ArtifactError: the file cannot be read, is not JSON, or holds no JSON object.
    """
    try:
        data = json.loads(path.read_text())
    except OSError as error:
        raise ArtifactError(f"cannot read {path} ({error.strerror or error}); make it readable "
                            "or rerun with --force to start the run afresh") from error
    except ValueError as error:  # not UTF-8, or not JSON
        raise ArtifactError(f"{path} is malformed ({error}); rerun with --force to start the "
                            "run afresh, or choose another --out") from error
    if not isinstance(data, dict):
        raise ArtifactError(f"{path} is malformed (not a JSON object); rerun with --force to "
                            "start the run afresh, or choose another --out")
    return data


# -- the lock --------------------------------------------------------------------------------


@contextlib.contextmanager
def _locked(folder: Path) -> Iterator[None]:
    """Hold ``folder``'s lock for the body of the ``with``; release it after, also on errors."""
    lock = folder / LOCK_FILE
    handle = _acquire_lock(lock)
    try:
        yield
    finally:
        _release_lock(lock, handle)


def _acquire_lock(lock: Path) -> int:
    """Take the exclusive ``flock`` of the file ``lock`` and record this process as its owner.

    Returns:
        The open descriptor that holds the lock.

    Raises:
        RunFolderLockedError: another process holds it.
        FolderAccessError: the lock file cannot be created, locked or written.
    """
    while True:
        handle = _open_lock_file(lock)
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = _lock_owner(handle)
            os.close(handle)
            raise RunFolderLockedError(
                f"{lock.parent} is in use by another snnpc run ({owner}, lock file {lock}); "
                "wait for it to finish or choose another --out") from None
        except OSError as error:
            os.close(handle)
            raise FolderAccessError(f"cannot lock {lock} ({error.strerror or error}); choose "
                                    "another --out") from error
        if _is_linked(handle, lock):
            break
        # The previous holder removed the file between our open and our flock: the lock we
        # hold is on a deleted file, so lock the file now at that path instead.
        os.close(handle)
    _write_owner(lock, handle)
    return handle


def _open_lock_file(lock: Path) -> int:
    """Open (or create) the lock file for reading and writing.

    Raises:
        FolderAccessError: the folder does not accept new files (permissions, read-only).
    """
    try:
        return os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as error:
        raise FolderAccessError(f"cannot write to {lock.parent} ({error.strerror or error}); "
                                "make it writable or choose another --out") from error


def _is_linked(handle: int, lock: Path) -> bool:
    """Whether the open file ``handle`` is still the file at the path ``lock``."""
    try:
        linked = os.stat(lock)
    except FileNotFoundError:
        return False
    opened = os.fstat(handle)
    return (opened.st_dev, opened.st_ino) == (linked.st_dev, linked.st_ino)


def _write_owner(lock: Path, handle: int) -> None:
    """Replace the lock file's content by this process's pid and host (for the messages).

    Raises:
        FolderAccessError: the write failed (a full disk, say); the lock is released.
    """
    owner = json.dumps({"pid": os.getpid(), "host": socket.gethostname()}) + "\n"
    try:
        os.ftruncate(handle, 0)
        os.pwrite(handle, owner.encode(), 0)
    except OSError as error:
        _release_lock(lock, handle)
        raise FolderAccessError(f"cannot write {lock} ({error.strerror or error}); choose "
                                "another --out") from error


def _lock_owner(handle: int) -> str:
    """``"pid P on host H"`` as recorded in the open lock file, or a placeholder if unreadable."""
    try:
        owner = json.loads(os.pread(handle, 4096, 0))
        return f"pid {int(owner['pid'])} on host {owner['host']}"
    except (OSError, ValueError, KeyError, TypeError):
        return "owner not yet recorded"


def _release_lock(lock: Path, handle: int) -> None:
    """Remove the lock file and close its descriptor, which releases the ``flock``."""
    try:
        lock.unlink(missing_ok=True)
    finally:
        os.close(handle)


# -- opening a run folder --------------------------------------------------------------------


@contextlib.contextmanager
def open_run_folder(path: Path, settings: dict[str, Any], force: bool = False,
                    missing_as: dict[str, Any] | None = None) -> Iterator[Path]:
    """Create or resume the run folder at ``path`` for ``settings``, locked for the ``with``.

    The folder is checked (and locked) before anything in it is read or deleted, and the lock
    is released when the ``with`` ends, also on an exception. ``missing_as`` gives, for settings
    added after a folder may have been written, the value the code used before they existed:
    a run whose ``settings.json`` lacks one resumes when ``settings`` holds that value, and
    its ``settings.json`` then records it.

    Yields:
        ``path``, as a `Path`.

    Raises:
        FolderAccessError: ``path`` is a file, or cannot be created, listed or written.
        RunFolderError: ``path`` holds files but no settings (whatever ``force``), or a run
            with other settings and ``force`` is False.
        RunFolderLockedError: another run holds the folder (whatever ``force``).
        ArtifactError: its ``settings.json`` is unreadable or malformed (and ``force`` is
            False).
    """
    path = Path(path)
    normalized = json.loads(json.dumps(settings, default=_json_default))
    known = json.loads(json.dumps(missing_as or {}, default=_json_default))
    _check_not_foreign(path)
    _make_folder(path)
    with _locked(path):
        _start_or_resume(path, normalized, force, known)
        yield path


def _check_not_foreign(path: Path) -> None:
    """Refuse a ``path`` that is a file, or a folder with files but no run settings.

    Such a folder is never written to nor deleted, not even with ``force``: it may be anything.

    Raises:
        FolderAccessError: ``path`` is not a folder, or cannot be listed.
        RunFolderError: ``path`` holds files but no ``settings.json``.
    """
    if not path.exists():
        return
    if not path.is_dir():
        raise FolderAccessError(f"{path} is a file, not a run folder; choose another --out")
    try:
        entries = [p for p in path.iterdir() if p.name != LOCK_FILE]
    except OSError as error:
        raise FolderAccessError(f"cannot list {path} ({error.strerror or error}); make it "
                                "readable or choose another --out") from error
    if entries and not (path / SETTINGS_FILE).exists():
        raise RunFolderError(f"{path} exists and is not a run folder; choose another --out")


def _make_folder(path: Path) -> None:
    """Create ``path`` and its parents if missing.

    Raises:
        FolderAccessError: a parent is a file, or there is no permission.
    """
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise FolderAccessError(f"cannot create {path} ({error.strerror or error}); choose "
                                "another --out") from error


def _start_or_resume(path: Path, settings: dict[str, Any], force: bool,
                     missing_as: dict[str, Any]) -> None:
    """In the locked folder ``path``: resume a run of ``settings``, or start one.

    Raises:
        RunFolderError: the folder holds a run of other settings and ``force`` is False.
        ArtifactError: its ``settings.json`` is unreadable or malformed (``force`` is False).
    """
    settings_path = path / SETTINGS_FILE
    if settings_path.exists():
        if not force:
            if _check_same_settings(settings_path, settings, missing_as):
                write_json_atomic(settings_path, settings)  # the missing keys, now recorded
            return
        _clear(path)
    write_json_atomic(settings_path, settings)


def _check_same_settings(settings_path: Path, settings: dict[str, Any],
                         missing_as: dict[str, Any]) -> bool:
    """Refuse to resume the run of ``settings_path`` with other ``settings``.

    Keys of ``missing_as`` that the saved settings lack are read as its values.

    Returns:
        Whether the saved settings lacked keys (that ``settings`` has at their ``missing_as``).

    Raises:
        RunFolderError: the saved settings differ (the message names the keys).
        ArtifactError: the saved settings are unreadable or malformed.
    """
    saved = _read_json(settings_path)
    existing = _with_missing(saved, missing_as, settings)
    if existing != settings:
        changed = sorted(k for k in set(existing) | set(settings)
                         if existing.get(k) != settings.get(k))
        raise RunFolderError(
            f"{settings_path.parent} holds a run with other settings ({', '.join(changed)}); "
            "use --force to overwrite it or --out for a new folder"
        )
    return saved != settings


def _with_missing(saved: dict[str, Any], missing_as: dict[str, Any],
                  settings: dict[str, Any]) -> dict[str, Any]:
    """``saved`` with the keys of ``missing_as`` that it lacks and ``settings`` has.

    A value that is a dict in all three (a task's settings nested in a grid's) is completed
    the same way, key by key.
    """
    completed = dict(saved)
    for key, value in missing_as.items():
        if key not in settings:
            continue
        if key not in saved:
            completed[key] = value
        elif all(isinstance(d.get(key), dict) for d in (saved, missing_as, settings)):
            completed[key] = _with_missing(saved[key], value, settings[key])
    return completed


def _clear(path: Path) -> None:
    """Delete everything in the run folder ``path`` but its lock and its settings.

    The settings go last (the caller rewrites them), so a clear that is interrupted leaves a
    folder that is still recognized as a run folder.
    """
    for entry in path.iterdir():
        if entry.name in (LOCK_FILE, SETTINGS_FILE):
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()
