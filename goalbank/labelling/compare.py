"""Blind comparison of goal versions by people: the evaluation of a people-ranked task.

Both versions play the same held-out seeds (the same per-episode action RNG as `goalbank
eval`), and each comparison shows version A's and version B's episode of one seed, sides drawn
at random. Items are opaque ids: the page never learns which version made an episode; the map
lives in the compare folder's `compare.json`, which the server does not serve. Protocol
(documented default): 40 seeds per pair of versions, each shown once per rater, so 40
comparisons per rater.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import secrets
from collections.abc import Callable
from pathlib import Path
from typing import Any

from goalbank.labelling.app import Item, LabelSession
from goalbank.labelling.media import write_frames
from goalbank.labelling.store import LabelStore

EPISODES = 40


def compare_folder(root: Path, task: str, refs: list[str], split: str, episodes: int) -> Path:
    digest = hashlib.sha256(json.dumps([refs, split, episodes]).encode()).hexdigest()[:12]
    return root / task / f"compare-{digest}"


def collect_versions(bank: Any, refs: list[str], split: str, episodes: int, folder: Path,
                     advance: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Roll out every version on the same seeds into `folder/<ref>/rollouts` (resumable), and
    write `compare.json`: the opaque item ids and what each one is."""
    from goalbank.envs import env_factory
    from goalbank.episode import policy_of
    from goalbank.evaluate import EVAL_SALT, recorded_spec
    from goalbank.pools import make_pool
    from goalbank.records import RolloutSet
    from goalbank.rollout import collect

    index = folder / "compare.json"
    if index.exists():
        return json.loads(index.read_text())
    items, versions, spec = {}, [], None
    secret = secrets.token_hex(8)
    for ref in refs:
        record = bank.get(ref)
        spec = recorded_spec(record.meta)
        adapter = policy_of(record, {}, False)
        seeds = spec.split(split).seeds.seeds(episodes)
        out = RolloutSet(folder / record.ref.replace(":", "_") / "rollouts")
        out.open({"task": spec.name, "split": split, "adapter": adapter.name, "goal_ref": record.ref,
                  "adapter_options": dict(adapter.build_options), "max_steps": spec.max_steps,
                  "policy_fingerprint": adapter.fingerprint, "sample_salt": EVAL_SALT}, record.goal)
        pool = make_pool(env_factory(spec, split, adapter), min(16, episodes))
        try:
            collect(adapter, pool, record.goal.to(adapter.goal_dtype), seeds, max_steps=spec.max_steps,
                    scenario=split, goal_ref=record.ref, salt=EVAL_SALT, out=out, progress=advance)
        finally:
            pool.close()
        versions.append(record.ref)
        for seed in seeds:
            item = hashlib.sha256(f"{secret}:{record.ref}:{seed}".encode()).hexdigest()[:16]
            items[item] = {"ref": record.ref, "seed": seed, "rollouts": str(out.root)}
    body = {"task": spec.name, "split": split, "versions": versions, "items": items,  # type: ignore[union-attr]
            "spec": spec.to_dict()}  # type: ignore[union-attr]
    folder.mkdir(parents=True, exist_ok=True)
    index.write_text(json.dumps(body, indent=1))
    return body


def compare_session(folder: Path, body: dict[str, Any]) -> LabelSession:
    """The blind session over a compare folder: fixed pairs (one per seed), frames per item."""
    from goalbank.records import RolloutSet
    from goalbank.registry import get_family
    from goalbank.tasks import spec_from_dict

    spec = spec_from_dict(body["spec"])
    adapter = get_family(spec.family).build_adapter(spec, {})
    by_key = {(v["ref"], v["seed"]): k for k, v in body["items"].items()}
    items: dict[str, Item] = {}
    for ref in body["versions"]:
        for traj in RolloutSet(next(v["rollouts"] for v in body["items"].values() if v["ref"] == ref)).load():
            key = by_key[(ref, traj.seed)]
            items[key] = Item(key, folder / "media" / key, write_frames(traj, folder / "media" / key, spec, adapter))
    a, b = body["versions"][:2]
    seeds = sorted({v["seed"] for v in body["items"].values()})
    pairs = [(by_key[(a, s)], by_key[(b, s)]) for s in seeds]
    return LabelSession(f"{spec.name}: blind comparison", items, LabelStore(folder / "labels.jsonl"), mode="compare",
                        pairs=pairs)


def ratings_of(folder: Path) -> tuple[dict[int, dict[str, Any]], dict[str, Any]]:
    """Per version number, its rating from this folder's labels; and the session's details."""
    from goalbank.labelling.ratings import RATING_RULE, decisive_counts, rate_versions

    body = json.loads((folder / "compare.json").read_text())
    labels = LabelStore(folder / "labels.jsonl").labels()
    key = {item: f"v{v['ref'].rsplit(':v', 1)[1]}" for item, v in body["items"].items()}
    ratings = rate_versions(labels, key)
    out = {int(v[1:]): r.to_dict() for v, r in ratings.items()}
    details = {"labels": len(labels), "raters": sorted({lab.rater for lab in labels}), "split": body["split"],
               "seeds": len({v["seed"] for v in body["items"].values()}), "versions": body["versions"],
               "decisive": decisive_counts(labels, key).to_dict(), "rating_rule": RATING_RULE,
               "protocol": "blind: one comparison per seed per rater, sides at random; openskill Thurstone-Mosteller"}
    return out, details


def store_ratings(bank: Any, folder: Path) -> dict[str, Any] | None:
    """Store this comparison's ratings in the bank (once per set of labels); None without labels."""
    from goalbank.bank.ratings import store_session
    from goalbank.bank.storage import AlreadyExists

    ratings, details = ratings_of(folder)
    if not ratings:
        return None
    body = json.loads((folder / "compare.json").read_text())
    labels = LabelStore(folder / "labels.jsonl").labels()  # the answers in force, after any undo
    # the rule is part of the session's name: the same labels rated by a later rule are a new session
    digest = hashlib.sha256(" ".join([details["rating_rule"], *(lab.id for lab in labels)]).encode()).hexdigest()[:12]
    session = f"{folder.name}-{digest}"
    with contextlib.suppress(AlreadyExists):  # these very labels were stored before: nothing new to keep
        store_session(bank, body["task"], session, ratings, details)
    return {"session": session, "ratings": ratings, **details}
