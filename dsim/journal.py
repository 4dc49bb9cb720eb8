"""A process's files written so that a crash at any instant leaves them readable (issue 8): the optimiser's
run record, the trainer's state, the e-stop's latch.

JSON Lines are appended a whole line at a time and synced; a line cut short by a crash is dropped (and cut
off the file) when the journal is read back. Whole files are replaced atomically: the old one or the new.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any


def append(path: Path, record: dict[str, Any]) -> None:
    """Add one record to a JSON Lines file and sync it to disk."""
    with open(path, "a") as f:
        f.write(json.dumps(record) + "\n")
        f.flush()
        os.fsync(f.fileno())


def read(path: Path) -> list[dict[str, Any]]:
    """The whole records of a JSON Lines file ([] if there is none). A last line without its newline (a
    crash while it was written) is cut off the file, so that the next `append` starts a clean line."""
    if not path.is_file():
        return []
    data = path.read_bytes()
    whole = data[:data.rfind(b"\n") + 1]
    if len(whole) != len(data):
        with open(path, "r+b") as f:
            f.truncate(len(whole))
    return [json.loads(line) for line in whole.decode().splitlines()]


def replace(path: Path, data: bytes) -> None:
    """Write a file atomically: a crash leaves the old file or the new one, never half of one."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def dump(path: Path, data: dict[str, Any]) -> None:
    """Write a JSON file atomically (`replace`)."""
    replace(path, (json.dumps(data, indent=1) + "\n").encode())


def load(path: Path) -> dict[str, Any] | None:
    """A JSON file written by `dump`, or None if there is none."""
    return json.loads(path.read_text()) if path.is_file() else None
