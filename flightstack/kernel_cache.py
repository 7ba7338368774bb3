"""Where the compiled kernels are cached: one folder per version of the sources.

numba's cache (``@njit(cache=True)``) checks a kernel against its own source file only. A kernel that
compiled in another module's constants or kernels (the packed-state offsets of flightstack.workspace
layouts, a step kernel calling another module's law) is loaded from the cache unchanged after that
other module changed: after a ``git pull`` a process flew the new Python around the old compiled code.
So the cache lives in a folder named after a hash of every source file of ``flightstack`` and ``sim``:
a changed source starts a cold cache, and an unchanged tree finds its kernels again.

The folder is ``<NUMBA_CACHE_DIR>/<hash>`` when NUMBA_CACHE_DIR is set (a folder of the user's, as a
cold-cache test gives), else ``.numba-cache/<hash>`` beside the packages (the checkout), or under
``~/.cache/holonomic-tricopter`` where that is not writable. NUMBA_CACHE_DIR is set to it for this
process and its children, before any kernel is declared (``flightstack`` imports this first). Of
the folders in the default place the newest ``KEEP`` stay.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
from pathlib import Path

__all__ = ["select", "source_hash", "KEEP"]

KEEP = 3  # cache folders kept in the default place (the current one and the two before it)
_ROOT = Path(__file__).resolve().parent.parent
_PACKAGES = ("flightstack", "sim")


def source_hash() -> str:
    """16 hex digits over the path and content of every .py file of the packages with kernels."""
    h = hashlib.sha1()
    for pkg in _PACKAGES:
        base = _ROOT / pkg
        for f in sorted(base.rglob("*.py")):
            h.update(str(f.relative_to(_ROOT)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _default_base() -> Path:
    local = _ROOT / ".numba-cache"
    try:
        local.mkdir(exist_ok=True)
        if os.access(local, os.W_OK):
            return local
    except OSError:
        pass
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "holonomic-tricopter"


def _prune(base: Path, current: Path) -> None:
    olds = sorted((d for d in base.iterdir() if d.is_dir() and d != current and len(d.name) == 16),
                  key=lambda d: d.stat().st_mtime, reverse=True)
    for d in olds[KEEP - 1:]:
        shutil.rmtree(d, ignore_errors=True)


def select() -> str:
    """Choose this process' cache folder (module doc) and point numba at it; returns it ("" when no
    folder can be made: numba's own default then)."""
    digest = source_hash()
    env = os.environ.get("NUMBA_CACHE_DIR")
    if env and Path(env).name == digest:  # chosen by the parent process
        path = Path(env)
    elif env:
        path = Path(env) / digest
    else:
        base = _default_base()
        path = base / digest
        if not path.exists():
            try:
                path.mkdir(parents=True, exist_ok=True)
            except OSError:  # nowhere to write: numba's own default (__pycache__ beside the sources)
                return ""
            _prune(base, path)
    os.environ["NUMBA_CACHE_DIR"] = str(path)
    numba = sys.modules.get("numba")
    if numba is not None:  # imported before us: its configuration read the environment already
        numba.config.CACHE_DIR = str(path)
    return str(path)
