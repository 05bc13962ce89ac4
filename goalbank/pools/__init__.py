"""Environment pools: a fixed number of env slots stepped together (goalbank.protocol.EnvPool).

* `serial`: in this process (workers = 0);
* `process`: worker processes (`TuneConfig.pool = "process"`, the default with workers > 0);
* `ray`: Ray actors (`pool = "ray"`), for Minecraft or a cluster.

All three step environments with the same function, so an episode is the same in each.
"""

from __future__ import annotations

from typing import Any

from goalbank.config import POOL_KINDS
from goalbank.errors import GoalbankError
from goalbank.pools.serial import SerialEnvPool
from goalbank.pools.steps import EnvFactory


def make_pool(make_env: EnvFactory, num_envs: int, workers: int = 0, kind: str = "process") -> Any:
    """workers = 0: in-process; otherwise `workers` workers of `kind` ("process" or "ray")."""
    if kind not in POOL_KINDS:
        raise GoalbankError(f"unknown worker pool {kind!r}", hint=f"use one of {', '.join(POOL_KINDS)}")
    if workers <= 0:
        return SerialEnvPool(make_env, num_envs)
    if kind == "ray":
        from goalbank.pools.ray_actors import RayEnvPool

        return RayEnvPool(make_env, num_envs, workers)
    from goalbank.pools.process import ProcessEnvPool

    return ProcessEnvPool(make_env, num_envs, workers)


__all__ = ["EnvFactory", "SerialEnvPool", "make_pool"]
