"""Goal-to-goal comparison from raw bytes (numpy only), for `goalbank diff`."""

from __future__ import annotations

from typing import Any

import numpy as np

from goalbank.bank.format import decode_floats, parse_goal_file, tensor_bytes
from goalbank.bank.store import GoalBank
from goalbank.errors import IncompatibleGoalError


def _vector(bank: GoalBank, ref: str) -> tuple[str, np.ndarray, dict[str, Any]]:
    task, version = bank.resolve(ref)
    key = bank.version_key(task, version)
    parsed = parse_goal_file(bank.storage.read(key), bank.storage.describe(key))
    info = parsed.header.tensors["goal"]
    return (
        f"{task}:v{version}",
        decode_floats(tensor_bytes(parsed.raw, parsed.header, "goal"), info.dtype),
        parsed.meta.metrics,
    )


def diff_goals(bank: GoalBank, a: str, b: str) -> dict[str, Any]:
    ra, va, ma = _vector(bank, a)
    rb, vb, mb = _vector(bank, b)
    if va.shape != vb.shape:
        raise IncompatibleGoalError(
            f"{ra} has {va.size} values and {rb} has {vb.size}; they cannot be compared",
            hint="compare goals of the same adapter and shape",
        )
    na, nb = float(np.linalg.norm(va)), float(np.linalg.norm(vb))
    cos = float(va @ vb / (na * nb)) if na > 0 and nb > 0 else float("nan")
    metrics = {}
    for split in sorted(set(ma) | set(mb)):
        xa, xb = ma.get(split, {}).get("mean"), mb.get(split, {}).get("mean")
        metrics[split] = {"a": xa, "b": xb, "delta": None if xa is None or xb is None else xb - xa}
    return {
        "a": ra,
        "b": rb,
        "cosine": cos,
        "l2": float(np.linalg.norm(va - vb)),
        "norm_a": na,
        "norm_b": nb,
        "metrics": metrics,
    }
