"""Run folders: every run writes into a folder of its own and never into another's."""

from __future__ import annotations

import os


def fresh_run_dir(path: str, explicit: bool) -> str:
    """Create and return a new, empty run folder.

    With an explicit path, that folder must not exist yet or be empty (an error
    otherwise: nothing on disk is overwritten). With a default path, a busy
    folder is left alone and `<path>-2`, `<path>-3`, ... is used instead.
    """
    def busy(p):
        return os.path.exists(p) and (not os.path.isdir(p) or os.listdir(p))

    if explicit:
        if busy(path):
            raise FileExistsError(f"run folder {path!r} already exists and is not empty; choose another --out")
        os.makedirs(path, exist_ok=True)
        return path
    candidate, n = path, 1
    while busy(candidate):
        n += 1
        candidate = f"{path}-{n}"
    os.makedirs(candidate, exist_ok=True)
    return candidate
