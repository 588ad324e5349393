"""Files of a run directory, written so that a kill at any instant leaves either the old file
or the new one, never half of one: write to a temporary file beside it, flush it to disk,
rename it over the target (``os.replace`` is atomic on POSIX)."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` (same suffix, so writers that go by it still do) that
    replaces ``path`` when the block ends without an exception, and is removed otherwise."""
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}")
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_atomic(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def check_writable_dir(path: str | Path, option: str = "--out") -> Path:
    """``path`` as a directory this process can write into (created if missing); a ValueError
    naming ``option`` otherwise. Called before any work, so no measurement is lost to a bad path."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{option}: expected a directory, got the file {str(path)!r:.120}")
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".civic-write-probe-{os.getpid()}"
        probe.write_text("")
        probe.unlink()
    except OSError as err:
        raise ValueError(f"{option}: cannot write into {str(path)!r:.120} ({err.strerror or err})") from None
    return path


def read_json_object(path: Path, field: str) -> dict:
    """The JSON object in ``path``; a ValueError starting with ``field`` and naming the file when
    it cannot be read or holds something else."""
    try:
        value = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{field}: {path} unreadable ({err!s:.80})") from None
    if not isinstance(value, dict):
        raise ValueError(f"{field}: {path}: expected a JSON object, got {type(value).__name__}")
    return value
