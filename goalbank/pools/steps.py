"""Stepping a group of environments: shared by every pool kind, so all give identical results."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from goalbank.protocol import StepResult

EnvFactory = Callable[[], Any]
StepParts = tuple[list[Any], np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]


def step_envs(envs: Sequence[Any], actions: Sequence[Any | None]) -> StepResult:
    """Step each environment whose action is not None; idle slots report nothing."""
    n = len(envs)
    obs: list[Any] = [None] * n
    rewards = np.zeros(n, dtype=np.float32)
    term = np.zeros(n, dtype=bool)
    trunc = np.zeros(n, dtype=bool)
    infos: list[dict[str, Any]] = [{} for _ in range(n)]
    for i, (env, a) in enumerate(zip(envs, actions, strict=True)):
        if a is None:
            continue
        o, r, te, tr, info = env.step(a)
        obs[i], rewards[i], term[i], trunc[i], infos[i] = o, float(r), bool(te), bool(tr), dict(info)
    return StepResult(obs=obs, rewards=rewards, terminated=term, truncated=trunc, infos=infos)


def step_parts(result: StepResult) -> StepParts:
    """A StepResult as plain picklable parts, for sending from a worker."""
    return result.obs, result.rewards, result.terminated, result.truncated, result.infos


def merge_step_parts(parts: Sequence[StepParts]) -> StepResult:
    """One StepResult from each worker's parts, in slot order."""
    return StepResult(
        obs=[o for p in parts for o in p[0]],
        rewards=np.concatenate([p[1] for p in parts]),
        terminated=np.concatenate([p[2] for p in parts]),
        truncated=np.concatenate([p[3] for p in parts]),
        infos=[i for p in parts for i in p[4]],
    )


def split_slots(num_envs: int, workers: int) -> list[int]:
    """How many environments each worker holds: as even as possible, never an empty worker."""
    workers = max(1, min(workers, num_envs))
    return [num_envs // workers + (1 if i < num_envs % workers else 0) for i in range(workers)]


def close_envs(envs: Sequence[Any]) -> None:
    for e in envs:
        close = getattr(e, "close", None)
        if close is not None:
            close()
