"""Storage backends: how a worker writes a batch of claims and finished trials, per storage.

==========  =====================================================================================
module      holds
==========  =====================================================================================
``base``    :class:`Backend`, the interface (create claims, finish one, finish a batch) and the
            claim's own system attributes
``generic`` any storage through Optuna's public API, one call per parameter and attribute
``journal`` a journal file: a batch's finish appended in one write
``rdb``     an RDB storage (SQLite, PostgreSQL): one transaction of bulk INSERTs per batch
==========  =====================================================================================

:func:`backend_for` picks one for a storage, once, when the worker is made.
"""

from __future__ import annotations

import optuna

from tunebench.tuning.backends.base import CLAIM, CLAIM_ATTRS, PAPER, Backend
from tunebench.tuning.backends.generic import GenericBackend
from tunebench.tuning.backends.journal import JournalBackend

__all__ = ["CLAIM", "CLAIM_ATTRS", "PAPER", "Backend", "GenericBackend", "JournalBackend",
           "backend_for"]  # fmt: skip


def backend_for(storage: optuna.storages.BaseStorage) -> Backend:
    """The backend of ``storage``: an RDB storage (also under Optuna's cache, as
    :func:`~tunebench.tuning.storage.open_storage` gives it) writes in bulk, a journal file in
    one append, any other storage one call at a time."""
    rdb = getattr(storage, "_backend", storage)
    if isinstance(rdb, optuna.storages.RDBStorage):
        # SQLAlchemy and Optuna's RDB models, slow to import, already loaded by the storage
        from tunebench.tuning.backends.rdb import RDBBackend

        return RDBBackend(rdb)
    if isinstance(storage, optuna.storages.JournalStorage) and hasattr(storage, "_backend"):
        return JournalBackend(storage)
    return GenericBackend(storage)
