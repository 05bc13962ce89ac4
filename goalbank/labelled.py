"""PGT when people, not a reward, rank the rollouts (tasks with `ranking = "human"`).

The paper's `explore_climb` is judged by people (TrueSkill over pairwise comparisons). Here
that is two invocations of `goalbank tune TASK`:

1. without `--labels`: roll out with the current goal, write every episode as an mp4 at the
   policy's resolution plus `to_label.jsonl` listing the trajectory ids, and stop (exit 2)
   saying where they are and what file to write;
2. with `--labels FILE` (JSONL `{"chosen": ID, "rejected": ID}` per line, or CSV): reuse those
   very rollouts (same run folder, nothing re-collected), tune the goal on the labelled pairs
   and store it. Further rounds start from it with `--from TASK:vN`.

No reward exists, so nothing is evaluated automatically: the stored goal records its pairs and
optimisation summary, and the next labelling round is the evaluation.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from goalbank.bank.store import GoalBank
from goalbank.errors import NoPreferenceSignalError
from goalbank.evaluate import env_factory
from goalbank.pairs import load_labelled_pairs
from goalbank.progress import bar
from goalbank.protocol import PolicyAdapter, Trajectory
from goalbank.records import RolloutSet, goal_sha256
from goalbank.rollout import collect, make_pool
from goalbank.tasks import TaskSpec
from goalbank.tuner import TuneConfig, config_digest, optimize_goal, save_json


def _write_video(path: Path, frames: np.ndarray, fps: int = 20) -> bool:
    """An episode as mp4 for a person to watch (the record itself stays lossless)."""
    try:
        import av
    except ImportError:
        return False
    h, w = frames.shape[1:3]
    with av.open(str(path), "w") as out:
        stream = out.add_stream("mpeg4", rate=fps)
        stream.width, stream.height = w - w % 2, h - h % 2
        stream.pix_fmt = "yuv420p"
        for f in frames:
            frame = av.VideoFrame.from_ndarray(
                np.ascontiguousarray(f[: h - h % 2, : w - w % 2]), format="rgb24"
            )
            for packet in stream.encode(frame):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    return True


def _label_sheet(run_dir: Path, trajs: list[Trajectory]) -> Path:
    videos = run_dir / "videos"
    videos.mkdir(exist_ok=True)
    sheet = run_dir / "to_label.jsonl"
    with sheet.open("w") as f:
        for t in trajs:
            frames = next((v for v in t.obs.values() if v.ndim == 4 and v.shape[-1] == 3), None)
            video = None
            if (
                frames is not None
                and frames.dtype == np.uint8
                and _write_video(videos / f"{t.id}.mp4", frames)
            ):
                video = str(videos / f"{t.id}.mp4")
            f.write(json.dumps({"id": t.id, "seed": t.seed, "length": t.length, "video": video}) + "\n")
    return sheet


def tune_from_labels(
    spec: TaskSpec,
    adapter: PolicyAdapter,
    bank: GoalBank,
    cfg: TuneConfig,
    *,
    labels: str | Path | None,
    start: str | None = None,
    adapter_options: dict[str, Any] | None = None,
    run_dir: Path | None = None,
    progress: Any = None,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """One labelled PGT round (see the module docstring); returns what was stored."""
    from goalbank.pgt import start_goal

    g_ref, parent = start_goal(spec, adapter, bank, start)
    ref_label = f"{spec.name}:v{parent}" if parent is not None else f"prompt ({goal_sha256(g_ref)[:12]})"
    key = config_digest(
        {"spec": spec.to_dict(), "fp": adapter.fingerprint, "g": goal_sha256(g_ref), "n": cfg.rollouts}
    )
    if run_dir is None:
        bank.init()
        run_dir = bank.root / "runs" / spec.name / f"labelled-{key}-seed{cfg.seed}"
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    rollouts = RolloutSet(run_dir / "rollouts")
    salt = f"labelled-{cfg.seed}"
    rollouts.open(
        {
            "task": spec.name,
            "split": "train",
            "adapter": adapter.name,
            "policy_fingerprint": adapter.fingerprint,
            "adapter_config": adapter.config(),
            "goal_ref": ref_label,
            "max_steps": spec.max_steps,
            "sample_salt": salt,
        },
        g_ref,
    )
    seeds = spec.rollout_seeds.seeds(cfg.rollouts)
    pool = make_pool(env_factory(spec, "train", adapter), min(cfg.envs, len(seeds)), cfg.workers)
    try:  # resumes: episodes already on disk are not collected again
        with bar(progress, f"rollouts for labelling ({spec.name})", len(seeds)) as advance:
            trajs, _ = collect(
                adapter, pool, g_ref, seeds, max_steps=spec.max_steps, scenario="train",
                goal_ref=ref_label, salt=salt, out=rollouts, progress=advance,
            )  # fmt: skip
    finally:
        pool.close()
    if labels is None:
        sheet = _label_sheet(run_dir, trajs)
        raise NoPreferenceSignalError(
            f"task {spec.name} is ranked by people: {len(trajs)} rollouts are ready to label in {run_dir}",
            hint=f"watch {run_dir / 'videos'}, write one JSON line per comparison "
            f'({{"chosen": ID, "rejected": ID}}, ids in {sheet}), then rerun with --labels FILE',
        )
    pairs = load_labelled_pairs(labels, [t.id for t in trajs])
    opt = optimize_goal(adapter, trajs, pairs, g_ref, cfg, progress=progress)
    if torch.equal(opt.goal, g_ref):
        log(f"no optimised goal beat g_ref on held-out labelled pairs; nothing stored ({run_dir})")
        return {"version": None, "run_dir": str(run_dir), "optimize": opt.summary(), "pairs": len(pairs)}
    rec = bank.put(
        spec.name,
        opt.goal,
        prompt=spec.prompt,
        adapter=adapter.name,
        policy_fingerprint=adapter.fingerprint,
        metrics={},
        parent=parent,
        method=f"pgt-{cfg.loss}-labelled",
        config={
            "tune": cfg.__dict__,
            "loss": cfg.loss_config().to_dict(),
            "likelihood": adapter.likelihood,
            "adapter_config": adapter.config(),
            "task_spec": spec.to_dict(),
            "adapter_options": adapter_options or {},
        },
        provenance={
            "labels": str(Path(labels).resolve()),
            "rollout_dir": str(rollouts.root),
            "n_rollouts": len(trajs),
            "pairs": len(pairs),
            "pair_mode": pairs.mode,
            "goal_ref": ref_label,
            "optimize": opt.summary(),
        },
    )
    out = {"version": rec.version, "run_dir": str(run_dir), "optimize": opt.summary(), "pairs": len(pairs)}
    save_json(run_dir / "result.json", out)
    return out
