"""Storage backends for the bank, behind one narrow `Storage` protocol (see `base`).

`LocalStorage` is a directory (the default); `MemoryStorage` lives in one process and proves
that the bank needs nothing but the protocol; `S3Storage` (`goalbank.bank.storage.s3`) is an
S3-compatible bucket for a team.
"""

from goalbank.bank.storage.base import AlreadyExists, Storage
from goalbank.bank.storage.local import LocalStorage
from goalbank.bank.storage.memory import MemoryStorage

__all__ = ["AlreadyExists", "LocalStorage", "MemoryStorage", "Storage"]
