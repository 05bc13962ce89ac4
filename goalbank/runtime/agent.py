"""`GoalAgent`: bank goals steering a frozen policy in a running agent or robot.

What a deployment needs beyond `goalbank.load`:
- **Checked once, then cheap.** `set_task` resolves a ref, checks the goal's integrity, policy
  fingerprint and shape (and its signature, with `trusted_keys`) once, and caches it; switching
  back to a task already served reads nothing from disk.
- **Aliases move only between episodes.** With `follow="prod"`, `begin_episode` re-resolves
  each slot's `TASK@prod`; a moved alias is picked up there, never mid-episode.
- **Never without a goal.** A bank that cannot be read, or a new version that fails its checks,
  leaves the slot on the last good version and logs the failure.
- **An audit trail.** Every episode records the exact versions that served it (`audit`), in
  memory and, with `audit_path`, as JSON lines a fleet operator can query.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from goalbank.bank.names import parse_ref
from goalbank.bank.signing import TrustedKeys
from goalbank.bank.store import GoalBank
from goalbank.errors import GoalbankError
from goalbank.protocol import PolicyAdapter
from goalbank.runtime.audit import AuditLog, EpisodeRecord


@dataclass(frozen=True)
class ServedGoal:
    """One checked goal version, as the agent serves it."""

    task: str
    version: int
    goal: torch.Tensor

    @property
    def ref(self) -> str:
        return f"{self.task}:v{self.version}"


@dataclass
class Slot:
    """One environment slot: what was asked for, what serves it, the episode in progress."""

    request: str | None = None  # the ref as given (TASK, TASK:vN or TASK@ALIAS)
    served: ServedGoal | None = None
    episode: EpisodeRecord | None = None
    generator: torch.Generator | None = None
    steps: int = 0
    seed: int | None = None
    #: the versions this episode serves, by request, fixed at its start (a planner's later
    #: sub-tasks included): an alias moved by then is picked up only at the next episode
    pinned: dict[str, ServedGoal] = field(default_factory=dict)


class GoalAgent:
    """A policy adapter bound to a bank, acting in `num_envs` environment slots.

    Typical loop: `set_task(ref)`, then per episode `begin_episode(slot)`, `act(obs)` each step,
    `end_episode(slot, success=...)`. `set_task(ref, slots=[i])` switches a slot mid-episode
    (a planner's next sub-task); it resets that slot's recurrent state, because the memory was
    built under another goal."""

    def __init__(self, policy: PolicyAdapter, bank: GoalBank | str | os.PathLike[str] | None = None, *,
                 num_envs: int = 1, follow: str | None = None,
                 trusted_keys: Iterable[str | os.PathLike[str]] | TrustedKeys | None = None,
                 allow_mismatch: bool = False, deterministic: bool = False, salt: str = "run",
                 audit_path: str | os.PathLike[str] | None = None, log: Callable[[str], None] | None = None) -> None:
        self.policy = policy
        self.bank = bank if isinstance(bank, GoalBank) else GoalBank(bank)
        self.follow, self.allow_mismatch, self.deterministic, self.salt = follow, allow_mismatch, deterministic, salt
        self.trusted = TrustedKeys.load(trusted_keys) if trusted_keys is not None else None
        self.slots = [Slot() for _ in range(num_envs)]
        self.state = policy.initial_state(num_envs)
        self.cache: dict[str, ServedGoal] = {}  # exact ref -> checked goal
        self.resolved: dict[str, str] = {}  # requested ref -> exact ref, as last resolved
        self.audit = AuditLog(Path(audit_path) if audit_path else None)
        self.log = log or (lambda message: None)
        self.episodes_started = 0
        self.batch_goal: tuple[tuple[int, ...], torch.Tensor] | None = None  # (versions per slot, goal batch)

    # --- goals ------------------------------------------------------------------------------
    def request_for(self, ref: str) -> str:
        """`TASK` means `TASK@follow` when following an alias."""
        r = parse_ref(ref)
        return f"{r.task}@{self.follow}" if self.follow and r.version is None and r.alias is None else ref

    def checked(self, task: str, version: int) -> ServedGoal:
        """The goal of `task:vN`, read and checked once (integrity, policy, shape, signature)."""
        from goalbank.deploy import load

        exact = f"{task}:v{version}"
        if exact not in self.cache:
            goal, _ = load(exact, self.bank, self.policy, allow_mismatch=self.allow_mismatch,
                           trusted_keys=self.trusted)
            placement = self.policy.placement
            self.cache[exact] = ServedGoal(task, version, placement.goal(goal.to(self.policy.goal_dtype)))
        return self.cache[exact]

    def resolve(self, request: str) -> ServedGoal:
        """Resolve and check `request` now (reads the bank unless it names a cached version).
        A followed alias the task does not have yet serves its latest version (as `eval --all`
        deploys), until the alias appears."""
        r = parse_ref(request)
        if r.version is not None and f"{r.task}:v{r.version}" in self.cache:
            return self.cache[f"{r.task}:v{r.version}"]
        lookup = request
        if r.alias is not None and r.alias == self.follow and r.alias not in self.bank.aliases(r.task):
            lookup = r.task
        task, version = self.bank.resolve(lookup)
        served = self.checked(task, version)
        self.resolved[request] = served.ref
        return served

    def set_task(self, ref: str, slots: Sequence[int] | None = None) -> ServedGoal:
        """Serve `ref` in `slots` (all by default). A ref served before is not read again: the
        version it resolved to last is reused (aliases move in `begin_episode`). Raises a
        GoalbankError, changing nothing, if the goal cannot be read or fails its checks."""
        request = self.request_for(ref)
        indices = self.slot_indices(slots)
        pinned = [self.slots[i].pinned.get(request) for i in indices if self.slots[i].episode is not None]
        served = (pinned[0] if pinned and pinned[0] is not None
                  else self.cache.get(self.resolved.get(request, "")) or self.resolve(request))
        for i in indices:
            slot = self.slots[i]
            slot.request, slot.served = request, slot.pinned.get(request, served) if slot.episode else served
            self.state = self.policy.reset_state(self.state, i)
            if slot.episode is not None:
                slot.episode.switch(served.ref, slot.steps)
        self.batch_goal = None
        return served

    def refreshed(self, request: str, current: ServedGoal | None) -> ServedGoal:
        """At an episode boundary: `request` resolved again (a moved alias picked up), or, if the
        bank cannot be read or the new version fails its checks, `current` (logged). Raises only
        when there is no good version to stay on."""
        if parse_ref(request).alias is None and current is not None:
            return current
        try:
            served = self.resolve(request)
        except Exception as e:  # any storage backend's failure: never leave the agent without a goal
            message = getattr(e, "message", str(e))
            self.audit.event("alias_check_failed", request=request, kept=current.ref if current else None,
                             error=message)
            self.log(f"{request}: {message}; staying on {current.ref if current else 'no goal'}")
            if current is None:
                raise
            return current
        if current is not None and served.ref != current.ref:
            self.audit.event("alias_moved", request=request, old=current.ref, new=served.ref)
            self.log(f"{request} moved: {current.ref} -> {served.ref}")
            self.batch_goal = None
        return served

    def follow_alias(self, i: int, requests: Sequence[str] = ()) -> None:
        """Fix the versions slot `i`'s next episode serves: its task and any later ones."""
        slot = self.slots[i]
        assert slot.request is not None
        slot.served = self.refreshed(slot.request, slot.served)
        pinned = {slot.request: slot.served}
        for request in requests:
            if request not in pinned:
                last = slot.pinned.get(request) or self.cache.get(self.resolved.get(request, ""))
                pinned[request] = self.refreshed(request, last)
        slot.pinned = pinned

    # --- episodes -----------------------------------------------------------------------------
    def slot_indices(self, slots: Sequence[int] | None) -> list[int]:
        indices = list(range(len(self.slots))) if slots is None else list(slots)
        if any(not 0 <= i < len(self.slots) for i in indices):
            raise GoalbankError(f"slot out of range: {indices} (the agent has {len(self.slots)})",
                                hint="use 0 .. num_envs - 1")
        return indices

    def begin_episode(self, slot: int = 0, seed: int | None = None, later_tasks: Sequence[str] = ()) -> EpisodeRecord:
        """Start an episode in `slot`: alias follow-up for its task and for `later_tasks` (a
        plan's next sub-tasks, so that they too are fixed for the whole episode), fresh recurrent
        state, the action RNG (a function of `seed` and the salt, as in evaluation)."""
        from goalbank.rollout import action_generator

        (i,) = self.slot_indices([slot])
        s = self.slots[i]
        if s.served is None:
            raise GoalbankError(f"slot {i} has no goal", hint="call set_task(ref) first")
        if s.episode is not None:  # never silently dropped from the audit trail
            self.end_episode(i, outcome="abandoned")
        self.follow_alias(i, [self.request_for(t) for t in later_tasks])
        self.state = self.policy.reset_state(self.state, i)
        self.episodes_started += 1
        s.steps, s.seed = 0, seed
        s.generator = action_generator(seed if seed is not None else self.episodes_started, self.salt)
        assert s.served is not None
        s.episode = EpisodeRecord(episode=self.episodes_started, slot=i, seed=seed, started=time.time(),
                                  served=[(s.served.ref, 0)])
        return s.episode

    def end_episode(self, slot: int = 0, *, success: bool | None = None, ret: float | None = None,
                    outcome: str = "", **extra: Any) -> EpisodeRecord:
        """Close `slot`'s episode and append it to the audit trail."""
        (i,) = self.slot_indices([slot])
        s = self.slots[i]
        if s.episode is None:
            raise GoalbankError(f"slot {i} has no episode in progress", hint="call begin_episode(slot) first")
        record = s.episode.close(steps=s.steps, success=success, ret=ret, outcome=outcome, **extra)
        self.audit.append(record)
        s.episode = None
        return record

    # --- acting -------------------------------------------------------------------------------
    def goals(self) -> torch.Tensor:
        """The goal for every slot: one tensor when all slots share it, else one row each."""
        versions = tuple(id(s.served) for s in self.slots)
        if self.batch_goal is not None and self.batch_goal[0] == versions:
            return self.batch_goal[1]
        served = [s.served for s in self.slots]
        if any(g is None for g in served):
            raise GoalbankError("a slot has no goal", hint="call set_task(ref) for every slot first")
        if all(g is served[0] for g in served):
            goal = served[0].goal  # type: ignore[union-attr]
        elif getattr(self.policy, "per_row_goals", False):
            goal = torch.stack([g.goal for g in served])  # type: ignore[union-attr]
        else:
            raise GoalbankError(f"the {self.policy.name} adapter takes one goal per batch, and the slots serve "
                                "different tasks", hint="use one GoalAgent per task, or num_envs=1")
        self.batch_goal = (versions, goal)
        return goal

    def act(self, observations: Sequence[Any]) -> list[Any]:
        """Actions for every slot, in the environment's own format, from raw observations (one
        per slot). Slots with no episode in progress get an action that the caller ignores."""
        if len(observations) != len(self.slots):
            raise GoalbankError(f"{len(observations)} observations for {len(self.slots)} slots",
                                hint="pass one observation per slot")
        pre = [self.policy.preprocess(o) for o in observations]
        batch = {k: np.stack([p[k] for p in pre]) for k in pre[0]}
        generators = None if self.deterministic else [s.generator or torch.Generator() for s in self.slots]
        with torch.no_grad():
            out = self.policy.act(batch, self.state, self.goals(), generators)
        self.state = out.state
        for s in self.slots:
            if s.episode is not None:
                s.steps += 1
        return [self.policy.env_action(out.actions, i) for i in range(len(self.slots))]
