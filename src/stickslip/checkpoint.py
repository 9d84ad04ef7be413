"""Finished work kept on disk, so that an interrupted ``calibrate`` or ``sensitivity`` resumes:
the calibration's rounds, the sensitivity design's batches.

A round is reused only where the rerun draws the very same parameters for it (the same
record, config, seed and budget replay the same random path), so a resumed run gives the
bits of an uninterrupted one and nothing of another run is mixed in."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np


def fingerprint(*parts) -> str:
    """A hash of the calibration's inputs (texts, numbers, arrays)."""
    digest = hashlib.sha256()
    for part in parts:
        data = np.ascontiguousarray(part).tobytes() if isinstance(part, np.ndarray) else repr(part).encode()
        digest.update(len(data).to_bytes(8, "little") + data)
    return digest.hexdigest()


class RoundCache:
    """Rounds ``r -> (z, s)`` (the drawn parameters on the z scale, their summaries) in one
    ``.npz`` file, written after each round (atomically: a kill leaves the last whole file)."""

    def __init__(self, path, key: str, chained: bool = True):
        self.path = Path(path) if path else None
        self.key = key
        self.chained = chained  # a round follows from the earlier ones (calibration), or not
        self.rounds: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.stale = False  # a file of another calibration (or unreadable): replaced, not used
        if self.path is None or not self.path.is_file():
            return
        try:
            with np.load(self.path, allow_pickle=False) as kept:
                if str(kept["key"]) != key:
                    self.stale = True
                    return
                for name in kept.files:
                    if name.startswith("z"):
                        self.rounds[int(name[1:])] = (kept[name], kept["s" + name[1:]])
        except (OSError, ValueError, KeyError, EOFError):
            self.stale, self.rounds = True, {}

    def get(self, r: int, z: np.ndarray):
        """The summaries of round ``r`` if it was run with exactly these parameters, else None."""
        kept = self.rounds.get(r)
        if kept is None or kept[0].shape != z.shape or not np.array_equal(kept[0], z):
            return None
        return kept[1]

    def put(self, r: int, z: np.ndarray, s: np.ndarray) -> None:
        if self.chained:  # the later rounds followed from the one replaced
            self.rounds = {k: v for k, v in self.rounds.items() if k < r}
        self.rounds[r] = (np.array(z), np.array(s))
        if self.path is None:
            return
        arrays = {"key": np.array(self.key)}
        for k, (zk, sk) in self.rounds.items():
            arrays[f"z{k}"], arrays[f"s{k}"] = zk, sk
        partial = self.path.with_name(self.path.name + ".partial")
        with open(partial, "wb") as handle:
            np.savez(handle, **arrays)
        os.replace(partial, self.path)

    def remove(self) -> None:
        if self.path is not None:
            self.path.unlink(missing_ok=True)
