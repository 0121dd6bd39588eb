"""A run folder: settings written once, every file written atomically, nothing overwritten.

A run folder holds one experiment. Its ``settings.json`` is written when the run starts; a
later run pointed at the same folder resumes it when the settings match, and is refused when
they differ (unless ``force``, which empties the folder first).
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

SETTINGS_FILE = "settings.json"


class RunFolderError(RuntimeError):
    """The run folder holds a different experiment."""


def write_atomic(path: Path, write: Callable[[Path], None]) -> None:
    """Call ``write(tmp)`` on a temporary file beside ``path``, then move it into place: a
    reader never sees a half-written ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        os.chmod(tmp, 0o644)  # mkstemp makes it private; results are for everyone to read
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_text_atomic(path: Path, text: str) -> None:
    write_atomic(path, lambda tmp: tmp.write_text(text))


def write_json_atomic(path: Path, data: Any) -> None:
    text = json.dumps(data, indent=2, sort_keys=True, default=_json_default)
    write_text_atomic(path, text + "\n")


def _json_default(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, (set, tuple)):
        return list(value)
    raise TypeError(f"not JSON serializable: {type(value).__name__}")


def open_run_folder(path: Path, settings: dict[str, Any], force: bool = False) -> Path:
    """Create or resume the run folder at ``path`` for ``settings``.

    Raises:
        RunFolderError: ``path`` holds a run with other settings, or files but no settings,
            and ``force`` is False.
    """
    path = Path(path)
    normalized = json.loads(json.dumps(settings, default=_json_default))
    settings_path = path / SETTINGS_FILE
    if path.exists() and any(path.iterdir()):
        if force:
            shutil.rmtree(path)
        elif not settings_path.exists():
            raise RunFolderError(f"{path} exists and is not a run folder; use --force or --out")
        else:
            existing = json.loads(settings_path.read_text())
            if existing != normalized:
                changed = sorted(
                    k for k in set(existing) | set(normalized)
                    if existing.get(k) != normalized.get(k)
                )
                raise RunFolderError(
                    f"{path} holds a run with other settings ({', '.join(changed)}); "
                    "use --force to overwrite it or --out for a new folder"
                )
            return path
    path.mkdir(parents=True, exist_ok=True)
    write_json_atomic(settings_path, normalized)
    return path
