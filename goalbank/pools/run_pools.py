"""Env pools kept open for a whole run instead of one per evaluation.

A 2-worker process pool takes about 9 s to start and a tune used to build some 25 of them
(issue 13). `RunPools` builds one pool per (split, adapter family) on first use and closes
them all when the run ends; episodes are unchanged, since an episode is defined by its seed
and every slot is reset with that seed before it runs.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from goalbank.pools import make_pool


class RunPools:
    """One pool per (split, adapter family), `envs` slots each, for the life of a run."""

    def __init__(self, spec: Any, envs: int, workers: int = 0, kind: str = "process") -> None:
        self.spec, self.envs, self.workers, self.kind = spec, envs, workers, kind
        self.pools: dict[tuple[str, str], Any] = {}
        self.built = 0  # how many pools this run started (a test and the benchmark read it)

    def get(self, split: str, adapter: Any) -> Any:
        key = (split, adapter.name)
        if key not in self.pools:
            from goalbank.envs import env_factory

            self.pools[key] = make_pool(env_factory(self.spec, split, adapter), self.envs, self.workers, self.kind)
            self.built += 1
        return self.pools[key]

    def close(self) -> None:
        pools, self.pools = list(self.pools.values()), {}
        for pool in pools:
            pool.close()

    def __enter__(self) -> RunPools:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@contextmanager
def leased_pool(pools: RunPools | None, spec: Any, split: str, adapter: Any, envs: int, workers: int = 0,
                kind: str = "process") -> Iterator[Any]:
    """The run's open pool for `split` (left open), or, outside a run, one built for this
    block and closed after it."""
    if pools is not None:
        yield pools.get(split, adapter)
        return
    from goalbank.envs import env_factory

    pool = make_pool(env_factory(spec, split, adapter), envs, workers, kind)
    try:
        yield pool
    finally:
        pool.close()


__all__ = ["RunPools", "leased_pool"]
