"""Run-folder locks: two ``reproduce`` invocations on one output folder never train the same run at once.

Before it trains a run, the invoking process writes ``running.lock`` (its PID and host) into the run's folder,
atomically and only if no live process holds it; it removes the lock when the run ends. A second invocation skips
the runs locked by a live process and says so. A lock left by a process that died (a killed session) is stale and
taken over; a lock written on another host (a shared file system) cannot be checked and counts as held.
"""

from __future__ import annotations

import json
import os
import socket
import tempfile
from pathlib import Path

#: The lock file in a run's folder.
LOCK = "running.lock"


def _is_alive(pid: int) -> bool:
    """Whether a process with this PID runs on this host (signal 0 checks without sending anything)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, owned by another user
        return True
    return True


def lock_holder(folder: Path) -> int | None:
    """The PID of the live process that holds ``folder``'s lock, ``None`` if none does (no lock, or a stale one).

    :param folder: a run's folder
    """
    try:
        record = json.loads((folder / LOCK).read_text())
    except FileNotFoundError:
        return None
    if record["host"] != socket.gethostname():
        return int(record["pid"])  # cannot be checked from here: held
    return int(record["pid"]) if _is_alive(int(record["pid"])) else None


def claim_run(folder: Path) -> int | None:
    """Lock ``folder`` for this process unless a live process holds it; a stale lock is taken over.

    :param folder: a run's folder (created if missing)
    :return: ``None`` when this process now holds the lock, else the PID of the process that does
    """
    folder.mkdir(parents=True, exist_ok=True)
    holder = lock_holder(folder)
    if holder is not None and holder != os.getpid():
        return holder
    (folder / LOCK).unlink(missing_ok=True)  # stale, or already ours
    with tempfile.NamedTemporaryFile("w", dir=folder, prefix=".lock", delete=False) as file:
        json.dump({"pid": os.getpid(), "host": socket.gethostname()}, file)
    try:
        os.link(file.name, folder / LOCK)  # atomic: fails if another process created the lock meanwhile
    except FileExistsError:
        return lock_holder(folder) or -1
    finally:
        os.unlink(file.name)
    return None


def release_run(folder: Path) -> None:
    """Remove ``folder``'s lock if this process holds it.

    :param folder: a run's folder
    """
    if lock_holder(folder) == os.getpid():
        (folder / LOCK).unlink(missing_ok=True)
