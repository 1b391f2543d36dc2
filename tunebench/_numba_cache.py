"""Keep numba's on-disk cache honest across source edits.

``numba.njit(cache=True)`` keys a compiled function on its *own* file's timestamp: when a
function it calls changes in another module (a controller, the plant), the simulator's cached
kernel silently keeps the old code. At import we hash every source file of the package and drop
the package's numba cache files when the hash differs from the one recorded beside them.

What it cannot see (met on 2026-12-21): a process that imported older sources and is still
compiling writes its kernels after a newer process has dropped the cache and stamped the new
sources, and they are then kept under the new stamp (two ulps of one tuning objective
differed). After editing the sources while runs are in flight, delete the ``*.nbi``/``*.nbc``
files under ``tunebench/``; an installed package, whose sources do not change, is not exposed.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent
_STAMP = _PACKAGE / "__pycache__" / "numba-sources.sha256"


def source_digest() -> str:
    h = hashlib.sha256()
    for path in sorted(_PACKAGE.rglob("*.py")):
        h.update(str(path.relative_to(_PACKAGE)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def drop_stale_cache() -> None:
    """Delete the package's *.nbi/*.nbc files (and the compiled kernels' markers, *.nbm) if
    any source changed since they were made."""
    try:
        digest = source_digest()
        if _STAMP.is_file() and _STAMP.read_text() == digest:
            return
        for cached in _PACKAGE.rglob("__pycache__/*.nb[icm]"):  # m: sim.warmup's markers
            cached.unlink(missing_ok=True)
        _STAMP.parent.mkdir(exist_ok=True)
        _STAMP.write_text(digest)
    except OSError:  # a read-only install: numba then caches elsewhere or not at all
        pass
