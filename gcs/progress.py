"""Progress bars for the transfers (tqdm on stderr), or none."""

from __future__ import annotations

__all__ = ["progress_bar"]


def progress_bar(total: int, desc: str, enabled: bool):
    """A tqdm bar over ``total`` items, or None when not ``enabled`` or tqdm is missing."""
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return None
    return tqdm(total=total, desc=desc, unit="item", leave=False)
