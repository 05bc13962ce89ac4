"""Turning a rollout set into (chosen, rejected) preference pairs.

Trajectories are integer indices into the rollout set. Three sources of preference:
- `select_top_bottom`: the paper's best-S versus worst-S by return;
- `select_success`: winners drawn at random among successes, losers among failures. With binary success
  the "best" episodes are just the easiest seeds (pitfall 4), and random winners were what helped;
- `select_all_successes`: every success against a failure, the data of BC on positives;
- `load_labelled_pairs`: human labels from a JSONL or CSV file.
Ties are broken at random but deterministically per seed, and a set with nothing to prefer fails loudly
with `NoPreferenceSignalError` instead of training on noise (pitfall 5).
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from goalbank.errors import GoalbankError, NoPreferenceSignalError

_NO_SIGNAL_HINT = (
    "PGT learns only from differences between rollouts, so the base policy must succeed sometimes "
    "(or returns must differ); try a different initial prompt, or collect more rollouts"
)


@dataclass(frozen=True)
class Pairs:
    """Pair i prefers trajectory `chosen[i]` over `rejected[i]`.

    `n_candidates_*` record how many trajectories were eligible for each side, so a report can say
    "50 pairs drawn from 120 successes and 180 failures" rather than only "50 pairs".
    """

    chosen: tuple[int, ...]
    rejected: tuple[int, ...]
    mode: str
    n_candidates_chosen: int
    n_candidates_rejected: int

    def __post_init__(self) -> None:
        if len(self.chosen) != len(self.rejected):
            raise GoalbankError(
                f"pairs need as many chosen as rejected trajectories, got {len(self.chosen)} and "
                f"{len(self.rejected)}",
                hint="build pairs with select_top_bottom, select_success or load_labelled_pairs",
            )
        for side in (self.chosen, self.rejected):
            if any(isinstance(i, bool) or not isinstance(i, int) or i < 0 for i in side):
                raise GoalbankError(
                    "pair entries must be non-negative trajectory indices",
                    hint="use the integer position of each trajectory in the rollout set",
                )
        same = [i for i, (c, r) in enumerate(zip(self.chosen, self.rejected, strict=True)) if c == r]
        if same:
            raise GoalbankError(
                f"pair {same[0]} prefers trajectory {self.chosen[same[0]]} over itself",
                hint="a pair must compare two different trajectories; drop or relabel it",
            )

    def __len__(self) -> int:
        return len(self.chosen)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (tuples become lists)."""
        return {
            "chosen": list(self.chosen),
            "rejected": list(self.rejected),
            "mode": self.mode,
            "n_candidates_chosen": self.n_candidates_chosen,
            "n_candidates_rejected": self.n_candidates_rejected,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Pairs:
        """Inverse of `to_dict`; missing keys are reported by name."""
        keys = ("chosen", "rejected", "mode", "n_candidates_chosen", "n_candidates_rejected")
        missing = [k for k in keys if k not in d]
        if missing:
            raise GoalbankError(
                f"pairs record is missing {', '.join(missing)}",
                hint="write pairs with Pairs.to_dict() and read them back unchanged",
            )
        return cls(
            chosen=tuple(d["chosen"]),
            rejected=tuple(d["rejected"]),
            mode=str(d["mode"]),
            n_candidates_chosen=int(d["n_candidates_chosen"]),
            n_candidates_rejected=int(d["n_candidates_rejected"]),
        )

    def split(self, holdout_frac: float, seed: int) -> tuple[Pairs, Pairs]:
        """Deterministic (train, held-out) split of the pairs.

        A held-out split is how the best goal is kept when DPO collapses (pitfall 2). Held-out gets
        round(frac * len) pairs, at least 1 and never all of them; both keep the original pair order.
        """
        if not (isinstance(holdout_frac, int | float) and 0 <= holdout_frac < 1):
            raise GoalbankError(
                f"holdout fraction must be in [0, 1), got {holdout_frac!r}",
                hint="use e.g. 0.2 to hold out a fifth of the pairs, or 0 for none",
            )
        n = len(self)
        if holdout_frac == 0:
            return self, self._subset([])
        if n < 2:
            raise GoalbankError(
                f"need at least 2 pairs to hold some out, got {n}",
                hint="collect more rollouts or set holdout to 0",
            )
        n_hold = min(max(1, round(holdout_frac * n)), n - 1)
        # pairs sharing a winner stay on one side, so held-out pairs never test a memorised winner
        groups: dict[int, list[int]] = {}
        for i, c in enumerate(self.chosen):
            groups.setdefault(c, []).append(i)
        order = list(groups.values())
        perm = np.random.default_rng(seed).permutation(len(order))
        held: list[int] = []
        for g in perm:
            if len(held) >= n_hold:
                break
            if len(held) + len(order[g]) < n:
                held += order[g]
        if not held:  # one winner in every pair: hold out pairs themselves
            held = [int(i) for i in np.random.default_rng(seed).permutation(n)[:n_hold]]
        held_set = set(held)
        train = [i for i in range(n) if i not in held_set]
        return self._subset(train), self._subset(sorted(held_set))

    def _subset(self, idx: Sequence[int]) -> Pairs:
        return Pairs(
            chosen=tuple(self.chosen[i] for i in idx),
            rejected=tuple(self.rejected[i] for i in idx),
            mode=self.mode,
            n_candidates_chosen=self.n_candidates_chosen,
            n_candidates_rejected=self.n_candidates_rejected,
        )


def _check_s(s: int) -> None:
    if isinstance(s, bool) or not isinstance(s, int | np.integer) or s < 1:
        raise GoalbankError(
            f"the number of pairs S must be a positive integer, got {s!r}",
            hint="the paper uses S around a sixth of the rollouts, e.g. S=50 for 300 rollouts",
        )


def select_top_bottom(scores: Sequence[float], s: int, seed: int) -> Pairs:
    """The paper's pairs: i-th best trajectory versus i-th worst, for the top/bottom S by score.

    Ties are ordered by a seeded random key. S is cut to n//2 and then to the largest S for which every
    rank pairing is strict (chosen score > rejected score); with every failure scoring 0 this caps S at
    the number of trajectories above the minimum. `n_candidates_chosen` counts trajectories scoring above
    the minimum, `n_candidates_rejected` those below the maximum.
    """
    _check_s(s)
    arr = np.asarray(scores, dtype=float)
    if arr.ndim != 1:
        raise GoalbankError(
            f"scores must be a flat sequence, one per rollout; got shape {arr.shape}",
            hint="pass one return per trajectory",
        )
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise GoalbankError(
            f"score of rollout {int(bad[0])} is {arr[bad[0]]}",
            hint="scores must be finite numbers; check the reward function for NaN/inf",
        )
    n = arr.size
    if n < 2:
        raise NoPreferenceSignalError(
            f"need at least 2 rollouts to form a preference pair, got {n}", hint=_NO_SIGNAL_HINT
        )
    keys = np.random.default_rng(seed).random(n)
    order = np.lexsort((keys, arr))  # ascending by score, ties by random key
    s_eff = 0
    for i in range(min(s, n // 2)):
        if arr[order[n - 1 - i]] > arr[order[i]]:
            s_eff += 1
        else:
            break
    if s_eff == 0:
        raise NoPreferenceSignalError(
            f"all {n} rollouts scored {float(arr[0])}, so no trajectory is better than another",
            hint=_NO_SIGNAL_HINT,
        )
    return Pairs(
        chosen=tuple(int(order[n - 1 - i]) for i in range(s_eff)),
        rejected=tuple(int(order[i]) for i in range(s_eff)),
        mode="top_bottom",
        n_candidates_chosen=int((arr > arr.min()).sum()),
        n_candidates_rejected=int((arr < arr.max()).sum()),
    )


def split_by_success(successes: Sequence[bool]) -> tuple[np.ndarray, np.ndarray]:
    """The indices of the successes and of the failures, after checking every flag is boolean
    and both sides are non-empty (nothing to prefer otherwise)."""
    flags: list[bool] = []
    for i, v in enumerate(successes):
        if isinstance(v, bool | np.bool_) or (isinstance(v, int | np.integer) and v in (0, 1)):
            flags.append(bool(v))
        else:
            raise GoalbankError(
                f"success flag of rollout {i} is {v!r}, not true/false",
                hint="pass one boolean per rollout, or use select_top_bottom for graded scores",
            )
    n = len(flags)
    succ = np.array([i for i, f in enumerate(flags) if f], dtype=np.int64)
    fail = np.array([i for i, f in enumerate(flags) if not f], dtype=np.int64)
    if succ.size == 0:
        raise NoPreferenceSignalError(f"0 successes out of {n} rollouts", hint=_NO_SIGNAL_HINT)
    if fail.size == 0:
        raise NoPreferenceSignalError(
            f"0 failures out of {n} rollouts: every rollout succeeded, so there is nothing to prefer against",
            hint="the goal already solves this task; evaluate on harder seeds, use graded scores with "
            "select_top_bottom, or collect more rollouts",
        )
    return succ, fail


def select_success(successes: Sequence[bool], s: int, seed: int) -> Pairs:
    """Binary-success pairs, drawn uniformly without replacement (seeded).

    With at least S successes and failures: S winners and S losers, paired in draw order. With
    fewer successes (a poor prompt), every success is a winner and each is paired with
    ceil(S / #successes) distinct losers, so the loss still sees about S pairs and far more of
    the failures than one loser per winner would show it (measured in docs/tasks.md)."""
    _check_s(s)
    succ, fail = split_by_success(successes)
    rng = np.random.default_rng(seed)
    winners = min(int(s), succ.size)
    per_winner = min(-(-int(s) // winners), fail.size)  # ceil(S / winners), at most every failure
    k = min(winners, fail.size) if per_winner == 1 else winners
    chosen = rng.choice(succ, size=k, replace=False)
    if per_winner == 1:
        pairs_c, pairs_r = [int(i) for i in chosen], [int(i) for i in rng.choice(fail, size=k, replace=False)]
    else:  # winner j meets losers j*m .. j*m+m-1 of one shuffled list (wrapping): distinct per winner
        losers = rng.permutation(fail)
        order = [(m, j) for m in range(per_winner) for j in range(k)][: int(s)]  # round by round, S in all
        pairs_c = [int(chosen[j]) for m, j in order]
        pairs_r = [int(losers[(j * per_winner + m) % fail.size]) for m, j in order]
    return Pairs(
        chosen=tuple(pairs_c),
        rejected=tuple(pairs_r),
        mode="success",
        n_candidates_chosen=int(succ.size),
        n_candidates_rejected=int(fail.size),
    )


def select_all_successes(successes: Sequence[bool], seed: int) -> Pairs:
    """Every success as a winner, each against one failure (drawn without replacement while
    they last, seeded): "BC on positives" trains on all the positives of its rollouts, not only
    the S winners a preference loss pairs, so an equal-data comparison does not starve it."""
    succ, fail = split_by_success(successes)
    rng = np.random.default_rng(seed)
    winners = rng.permutation(succ)
    losers = rng.permutation(fail)
    return Pairs(
        chosen=tuple(int(i) for i in winners),
        rejected=tuple(int(losers[j % fail.size]) for j in range(winners.size)),
        mode="all_successes",
        n_candidates_chosen=int(succ.size),
        n_candidates_rejected=int(fail.size),
    )


def _file_error(path: Path, line: int | None, what: str, hint: str) -> GoalbankError:
    where = f"{path}" if line is None else f"{path}, line {line}"
    return GoalbankError(f"{where}: {what}", hint=hint)


def _read_jsonl(path: Path, text: str) -> list[tuple[int, str, str]]:
    rows: list[tuple[int, str, str]] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as e:
            raise _file_error(
                path,
                lineno,
                f"not valid JSON ({e.msg})",
                'write one object per line, e.g. {"chosen": "traj_003", "rejected": "traj_117"}',
            ) from None
        if not isinstance(obj, dict) or not all(isinstance(obj.get(k), str) for k in ("chosen", "rejected")):
            raise _file_error(
                path,
                lineno,
                "expected an object with string fields 'chosen' and 'rejected'",
                'write one object per line, e.g. {"chosen": "traj_003", "rejected": "traj_117"}',
            )
        rows.append((lineno, obj["chosen"], obj["rejected"]))
    return rows


def _read_csv(path: Path, text: str) -> list[tuple[int, str, str]]:
    hint = "the first line must be the header 'chosen,rejected', then one 'ID,ID' pair per line"
    reader = csv.reader(text.splitlines())
    rows: list[tuple[int, str, str]] = []
    header: list[str] | None = None
    for fields in reader:
        lineno = reader.line_num
        if not fields or all(not f.strip() for f in fields):
            continue
        cells = [f.strip() for f in fields]
        if header is None:
            if cells != ["chosen", "rejected"]:
                raise _file_error(path, lineno, f"header is {','.join(cells)!r}, not 'chosen,rejected'", hint)
            header = cells
            continue
        if len(cells) != 2 or not all(cells):
            raise _file_error(path, lineno, f"expected 2 non-empty fields, got {fields!r}", hint)
        rows.append((lineno, cells[0], cells[1]))
    return rows


def is_label_page_log(text: str) -> bool:
    """True for the labelling page's log (its lines carry a "kind"), not a chosen/rejected list."""
    first = next((line for line in text.splitlines() if line.strip()), "")
    try:
        row = json.loads(first)
    except ValueError:
        return False
    return isinstance(row, dict) and "kind" in row


def load_labelled_pairs(path: str | Path, ids: Sequence[str]) -> Pairs:
    """Human-labelled pairs from JSONL ({"chosen": id, "rejected": id} per line) or CSV (header
    `chosen,rejected`), mapped to indices by position in `ids`.

    The format follows the suffix (.jsonl/.ndjson/.json or .csv), else the first character ('{' is
    JSONL). Blank lines are skipped; repeated pairs are kept (a pair labelled twice counts twice).
    `n_candidates_*` count the distinct chosen / rejected trajectories.
    """
    p = Path(path)
    index: dict[str, int] = {}
    for i, tid in enumerate(ids):
        if tid in index:
            raise GoalbankError(
                f"trajectory id {tid!r} appears twice in the rollout set",
                hint="give every trajectory a unique id before loading labels",
            )
        index[tid] = i
    try:
        text = p.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise _file_error(p, None, "labels file not found", "check the labels file path") from None
    except (OSError, UnicodeDecodeError) as e:
        raise _file_error(p, None, f"cannot read labels file ({e})", "pass a UTF-8 JSONL or CSV file") from e
    suffix = p.suffix.lower()
    if is_label_page_log(text):  # `goalbank label`'s log: answers with undo records, who and when
        from goalbank.labelling.store import LabelStore

        rows = [(i, c, r) for i, (c, r) in enumerate(LabelStore(p).pairs(), start=1)]
    elif suffix in (".jsonl", ".ndjson", ".json"):
        rows = _read_jsonl(p, text)
    elif suffix == ".csv":
        rows = _read_csv(p, text)
    else:
        rows = _read_jsonl(p, text) if text.lstrip().startswith("{") else _read_csv(p, text)
    if not rows:
        raise _file_error(
            p,
            None,
            "no labelled pairs in the file",
            'label at least one pair: JSONL {"chosen": ID, "rejected": ID} or CSV "chosen,rejected"',
        )
    chosen: list[int] = []
    rejected: list[int] = []
    known = ", ".join(repr(t) for t in list(index)[:3]) + (", ..." if len(index) > 3 else "")
    for lineno, c, r in rows:
        for field, tid in (("chosen", c), ("rejected", r)):
            if tid not in index:
                raise _file_error(
                    p,
                    lineno,
                    f"unknown trajectory id {tid!r} in '{field}'",
                    f"ids must match the rollout set ({len(index)} ids: {known or 'none'}); "
                    "label the rollouts that were actually collected",
                )
        if c == r:
            raise _file_error(
                p,
                lineno,
                f"pair prefers {c!r} over itself",
                "a pair must compare two different trajectories; fix or delete this line",
            )
        chosen.append(index[c])
        rejected.append(index[r])
    return Pairs(
        chosen=tuple(chosen),
        rejected=tuple(rejected),
        mode="labelled",
        n_candidates_chosen=len(set(chosen)),
        n_candidates_rejected=len(set(rejected)),
    )
