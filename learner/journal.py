"""The session journal: an append-only file of JSON lines, one record per prompt, answer,
parameter set, rollout result and learner update, each written, flushed and fsynced before
the session goes on, so a session killed at any instant loses at most the record being written.

A record is ``{"seq": n, "type": ..., "wall_time": ..., **fields}``; ``seq`` counts from 0.
A line cut short by a kill (no final newline, or not JSON) is the one torn record: reading
drops it, and opening the journal to append moves it into a ``torn`` record, so the file stays
one JSON object per line. A new journal's file comes into being with its first record, written
atomically (``gateway.files.write_atomic``): a kill before or during it leaves no journal, never
an empty or half one that a new session would refuse and a resume could not read.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from gateway.files import write_atomic


class JournalError(ValueError):
    """A journal that cannot be read: names the file and the line."""


def read_journal(path: str | Path) -> tuple[list[dict], str | None, int]:
    """The complete records of ``path``, the torn tail (None if the file ends cleanly) and the
    length in bytes of the complete part."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise JournalError(f"journal {path}: cannot read: {err.strerror}") from None
    records: list[dict] = []
    good = 0
    lines = data.split(b"\n")
    tail = lines.pop()  # after the last newline: empty when the last record is complete
    for number, line in enumerate(lines, start=1):
        try:
            record = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError):
            if number == len(lines) and not tail:
                return records, line.decode(errors="replace"), good
            raise JournalError(f"{path}:{number}: expected one JSON record per line, got {line[:60]!r}") from None
        if not isinstance(record, dict) or record.get("seq") != len(records):
            raise JournalError(f"{path}:{number}: seq: expected {len(records)}, got {record.get('seq')!r:.20}")
        records.append(record)
        good += len(line) + 1
    return records, tail.decode(errors="replace") if tail else None, good


class Journal:
    """Appends records to ``path`` (created if missing); ``records`` are those already there."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        fresh = not self.path.exists()
        self.records, torn, good = ([], None, 0) if fresh else read_journal(self.path)
        if torn is not None:  # cut the torn bytes off and keep what they said as a record of its own
            with self.path.open("r+b") as f:
                f.truncate(good)
        self._file = None if fresh else self.path.open("a", encoding="utf-8")  # fresh: created by the first write
        if torn is not None:
            self.write("torn", text=torn[:2000])

    def write(self, type_: str, **fields) -> dict:
        """Append one record and make it durable before returning it."""
        record = {"seq": len(self.records), "type": type_, "wall_time": round(time.time(), 3), **fields}
        line = json.dumps(record) + "\n"
        if self._file is None:  # the first record creates the file, atomically
            write_atomic(self.path, line)  # durable: the file and its directory entry
            self._file = self.path.open("a", encoding="utf-8")
        else:
            self._file.write(line)
            self._file.flush()
            os.fsync(self._file.fileno())
        self.records.append(record)
        return record

    def close(self) -> None:
        if self._file is not None:
            self._file.close()

    def __enter__(self) -> "Journal":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
