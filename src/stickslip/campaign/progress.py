"""The progress bar of long runs (campaigns, maps): tqdm on stderr, or nothing."""

from __future__ import annotations


class _NoBar:
    def update(self, n):
        pass

    def close(self):
        pass


def progress_bar(total: int, initial: int, enabled: bool, desc: str):
    """A tqdm bar of ``total`` realizations starting at ``initial`` (a no-op when disabled)."""
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="real", desc=desc, smoothing=0.1)
