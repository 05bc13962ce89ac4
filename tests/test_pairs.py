from __future__ import annotations

from pathlib import Path

import pytest

from goalbank.errors import GoalbankError, NoPreferenceSignalError
from goalbank.pairs import Pairs, load_labelled_pairs, select_success, select_top_bottom

# ---------------------------------------------------------------- top/bottom


def test_top_bottom_pairs_best_with_worst() -> None:
    scores = [3.0, 9.0, 1.0, 7.0, 5.0, 0.0]
    p = select_top_bottom(scores, s=2, seed=0)
    assert p.mode == "top_bottom"
    assert p.chosen == (1, 3)  # 9.0, 7.0
    assert p.rejected == (5, 2)  # 0.0, 1.0
    assert len(p) == 2
    assert (p.n_candidates_chosen, p.n_candidates_rejected) == (5, 5)


def test_top_bottom_caps_s_at_half() -> None:
    p = select_top_bottom([4.0, 3.0, 2.0, 1.0, 0.0], s=10, seed=0)
    assert p.chosen == (0, 1)
    assert p.rejected == (4, 3)
    assert not set(p.chosen) & set(p.rejected)


def test_top_bottom_caps_s_when_scores_tie_across_the_boundary() -> None:
    # two successes, four failures at 0: only two strict pairings exist
    scores = [0.0, 1.0, 0.0, 0.0, 2.0, 0.0]
    p = select_top_bottom(scores, s=3, seed=1)
    assert p.chosen == (4, 1)
    assert len(p.rejected) == 2 and all(scores[i] == 0.0 for i in p.rejected)
    assert min(scores[c] for c in p.chosen) > max(scores[r] for r in p.rejected)


def test_top_bottom_ties_are_random_but_deterministic_per_seed() -> None:
    # one winner, then ten trajectories tied at 0: which loser is picked depends on the seed only
    scores = [1.0] + [0.0] * 10
    picks = {select_top_bottom(scores, s=1, seed=seed).rejected for seed in range(20)}
    assert len(picks) > 1
    for seed in (0, 7):
        assert select_top_bottom(scores, s=1, seed=seed) == select_top_bottom(scores, s=1, seed=seed)


def test_top_bottom_ties_among_winners_are_random() -> None:
    scores = [5.0] * 8 + [0.0] * 8
    picks = {select_top_bottom(scores, s=2, seed=seed).chosen for seed in range(20)}
    assert len(picks) > 1
    assert all(all(scores[i] == 5.0 for i in c) for c in picks)


def test_top_bottom_all_equal_is_no_signal() -> None:
    with pytest.raises(NoPreferenceSignalError) as info:
        select_top_bottom([0.0] * 300, s=50, seed=0)
    err = info.value
    assert "all 300 rollouts scored 0.0" in str(err)
    assert err.hint is not None
    assert "succeed sometimes" in err.hint and "initial prompt" in err.hint and "more rollouts" in err.hint


def test_top_bottom_single_rollout_is_no_signal() -> None:
    with pytest.raises(NoPreferenceSignalError, match="at least 2 rollouts"):
        select_top_bottom([1.0], s=1, seed=0)


@pytest.mark.parametrize("bad", [0, -1, 1.5, True])
def test_top_bottom_rejects_bad_s(bad: object) -> None:
    with pytest.raises(GoalbankError, match="positive integer"):
        select_top_bottom([1.0, 0.0], s=bad, seed=0)  # type: ignore[arg-type]


def test_top_bottom_rejects_nan_scores() -> None:
    with pytest.raises(GoalbankError, match="rollout 1"):
        select_top_bottom([1.0, float("nan"), 0.0], s=1, seed=0)


# ---------------------------------------------------------------- success


def test_success_mode_draws_from_each_side() -> None:
    flags = [True, False, False, True, False, True, False, False]
    p = select_success(flags, s=3, seed=3)
    assert p.mode == "success"
    assert len(p) == 3
    assert sorted(p.chosen) == [0, 3, 5]
    assert all(not flags[i] for i in p.rejected)
    assert len(set(p.rejected)) == 3
    assert (p.n_candidates_chosen, p.n_candidates_rejected) == (3, 5)


def test_rare_successes_meet_several_distinct_losers_each() -> None:
    flags = [True, False, False, True, False, True, False, False]
    p = select_success(flags, s=10, seed=3)
    assert len(p) == 10  # S pairs although only 3 rollouts succeeded
    assert set(p.chosen) == {0, 3, 5}
    counts = sorted(p.chosen.count(w) for w in (0, 3, 5))
    assert counts == [3, 3, 4]  # spread evenly over the winners
    for w in (0, 3, 5):
        losers = [r for c, r in zip(p.chosen, p.rejected, strict=True) if c == w]
        assert len(set(losers)) == len(losers) and not any(flags[r] for r in losers)


def test_held_out_pairs_never_share_a_winner_with_training_pairs() -> None:
    flags = [True] * 4 + [False] * 40
    train, held = select_success(flags, s=20, seed=0).split(0.25, seed=1)
    assert len(held) >= 1 and not set(train.chosen) & set(held.chosen)


def test_success_mode_caps_at_failures() -> None:
    p = select_success([True] * 6 + [False] * 2, s=5, seed=0)
    assert len(p) == 2
    assert sorted(p.rejected) == [6, 7]


def test_success_mode_is_random_but_deterministic() -> None:
    flags = [True] * 20 + [False] * 20
    picks = {select_success(flags, s=3, seed=seed).chosen for seed in range(10)}
    assert len(picks) > 1
    assert select_success(flags, s=3, seed=4) == select_success(flags, s=3, seed=4)


def test_success_mode_no_successes() -> None:
    with pytest.raises(NoPreferenceSignalError) as info:
        select_success([False] * 300, s=50, seed=0)
    assert "0 successes out of 300" in str(info.value)
    assert info.value.hint is not None and "initial prompt" in info.value.hint


def test_success_mode_no_failures() -> None:
    with pytest.raises(NoPreferenceSignalError, match="0 failures out of 4"):
        select_success([True] * 4, s=2, seed=0)


def test_success_mode_rejects_non_boolean_flags() -> None:
    with pytest.raises(GoalbankError, match="rollout 1"):
        select_success([True, 0.5, False], s=1, seed=0)  # type: ignore[list-item]


# ---------------------------------------------------------------- Pairs


def _pairs(n: int) -> Pairs:
    return Pairs(
        chosen=tuple(range(n)),
        rejected=tuple(range(n, 2 * n)),
        mode="success",
        n_candidates_chosen=n,
        n_candidates_rejected=n,
    )


def test_pairs_round_trip() -> None:
    p = select_top_bottom([3.0, 1.0, 2.0, 0.0], s=2, seed=0)
    d = p.to_dict()
    assert d["chosen"] == [0, 2] and d["mode"] == "top_bottom"
    assert Pairs.from_dict(d) == p


def test_pairs_from_dict_names_missing_keys() -> None:
    with pytest.raises(GoalbankError, match="mode"):
        Pairs.from_dict(
            {"chosen": [0], "rejected": [1], "n_candidates_chosen": 1, "n_candidates_rejected": 0}
        )


def test_pairs_reject_self_pairs_and_length_mismatch() -> None:
    with pytest.raises(GoalbankError, match="over itself"):
        Pairs((1,), (1,), "labelled", 1, 1)
    with pytest.raises(GoalbankError, match="as many"):
        Pairs((1, 2), (3,), "labelled", 2, 1)


def test_split_sizes_and_determinism() -> None:
    p = _pairs(10)
    train, held = p.split(0.2, seed=0)
    assert (len(train), len(held)) == (8, 2)
    assert sorted(train.chosen + held.chosen) == list(range(10))
    # each pair stays intact
    assert all(r == c + 10 for c, r in zip(held.chosen, held.rejected, strict=True))
    assert p.split(0.2, seed=0) == (train, held)
    others = {p.split(0.2, seed=s)[1].chosen for s in range(10)}
    assert len(others) > 1
    assert held.mode == "success" and held.n_candidates_chosen == 10


def test_split_minimum_one_and_train_never_empty() -> None:
    assert [len(x) for x in _pairs(3).split(0.01, seed=0)] == [2, 1]
    assert [len(x) for x in _pairs(2).split(0.9, seed=0)] == [1, 1]
    train, held = _pairs(4).split(0.0, seed=0)
    assert (len(train), len(held)) == (4, 0)


def test_split_needs_two_pairs() -> None:
    with pytest.raises(GoalbankError, match="at least 2 pairs") as info:
        _pairs(1).split(0.2, seed=0)
    assert info.value.hint is not None and "holdout to 0" in info.value.hint


@pytest.mark.parametrize("frac", [-0.1, 1.0, 2.0])
def test_split_rejects_bad_fraction(frac: float) -> None:
    with pytest.raises(GoalbankError, match="holdout fraction"):
        _pairs(4).split(frac, seed=0)


# ---------------------------------------------------------------- labelled

IDS = ["ep_a", "ep_b", "ep_c", "ep_d"]
GOOD = '{"chosen": "ep_a", "rejected": "ep_b"}\n'


def test_labelled_jsonl(tmp_path: Path) -> None:
    f = tmp_path / "labels.jsonl"
    f.write_text(
        '{"chosen": "ep_c", "rejected": "ep_a"}\n\n{"chosen": "ep_c", "rejected": "ep_d", "note": "x"}\n'
    )
    p = load_labelled_pairs(f, IDS)
    assert p.chosen == (2, 2) and p.rejected == (0, 3)
    assert p.mode == "labelled"
    assert (p.n_candidates_chosen, p.n_candidates_rejected) == (1, 2)


def test_labelled_csv(tmp_path: Path) -> None:
    f = tmp_path / "labels.csv"
    f.write_text("chosen,rejected\nep_b,ep_a\n ep_d , ep_c \n")
    p = load_labelled_pairs(str(f), IDS)
    assert p.chosen == (1, 3) and p.rejected == (0, 2)


def test_labelled_sniffs_format_without_suffix(tmp_path: Path) -> None:
    j = tmp_path / "labels.txt"
    j.write_text('{"chosen": "ep_b", "rejected": "ep_a"}\n')
    c = tmp_path / "labels.dat"
    c.write_text("chosen,rejected\nep_b,ep_a\n")
    assert load_labelled_pairs(j, IDS) == load_labelled_pairs(c, IDS)


@pytest.mark.parametrize(
    ("name", "text", "match"),
    [
        (
            "l.jsonl",
            GOOD + '{"chosen": "ep_z", "rejected": "ep_b"}\n',
            r"line 2: unknown trajectory id 'ep_z' in 'chosen'",
        ),
        ("l.jsonl", '{"chosen": "ep_a", "rejected": "ep_a"}\n', r"line 1: pair prefers 'ep_a' over itself"),
        ("l.jsonl", GOOD + '{"chosen": "ep_a",\n', r"line 2: not valid JSON"),
        ("l.jsonl", '["ep_a", "ep_b"]\n', r"line 1: expected an object"),
        ("l.jsonl", '{"chosen": "ep_a"}\n', r"line 1: expected an object"),
        ("l.jsonl", "", r"no labelled pairs"),
        ("l.jsonl", "\n\n", r"no labelled pairs"),
        ("l.csv", "chosen,rejected\n", r"no labelled pairs"),
        ("l.csv", "", r"no labelled pairs"),
        ("l.csv", "winner,loser\nep_a,ep_b\n", r"line 1: header"),
        ("l.csv", "chosen,rejected\nep_a,ep_b\nep_c\n", r"line 3: expected 2 non-empty fields"),
        ("l.csv", "chosen,rejected\nep_a,ep_b,ep_c\n", r"line 2: expected 2 non-empty fields"),
        ("l.csv", "chosen,rejected\nep_a,ep_q\n", r"line 2: unknown trajectory id 'ep_q' in 'rejected'"),
        ("l.csv", "chosen,rejected\nep_b,ep_b\n", r"line 2: pair prefers 'ep_b' over itself"),
    ],
)
def test_labelled_errors_name_file_line_and_fix(tmp_path: Path, name: str, text: str, match: str) -> None:
    f = tmp_path / name
    f.write_text(text)
    with pytest.raises(GoalbankError, match=match) as info:
        load_labelled_pairs(f, IDS)
    assert str(f) in str(info.value)
    assert info.value.hint


def test_labelled_missing_file(tmp_path: Path) -> None:
    with pytest.raises(GoalbankError, match="not found"):
        load_labelled_pairs(tmp_path / "nope.jsonl", IDS)


def test_labelled_duplicate_ids_in_rollout_set(tmp_path: Path) -> None:
    f = tmp_path / "l.csv"
    f.write_text("chosen,rejected\nep_a,ep_b\n")
    with pytest.raises(GoalbankError, match="appears twice"):
        load_labelled_pairs(f, ["ep_a", "ep_b", "ep_a"])


def test_all_successes_makes_every_success_a_winner_once_against_failures() -> None:
    from goalbank.pairs import select_all_successes

    flags = [True, False, True, True, False, False, True, False, False, False]
    pairs = select_all_successes(flags, seed=3)
    assert sorted(pairs.chosen) == [0, 2, 3, 6]  # every success, once (select_success(S=2) would take 2)
    assert all(not flags[r] for r in pairs.rejected) and len(set(pairs.rejected)) == 4  # distinct while they last
    assert pairs.mode == "all_successes" and (pairs.n_candidates_chosen, pairs.n_candidates_rejected) == (4, 6)
    assert select_all_successes(flags, seed=3) == pairs  # seeded
    more = select_all_successes([True] * 5 + [False] * 2, seed=0)
    assert sorted(more.chosen) == [0, 1, 2, 3, 4] and set(more.rejected) == {5, 6}  # failures reused when fewer


@pytest.mark.parametrize("flags", [[False, False], [True, True]])
def test_all_successes_without_a_success_or_a_failure_has_no_signal(flags: list[bool]) -> None:
    from goalbank.errors import NoPreferenceSignalError
    from goalbank.pairs import select_all_successes

    with pytest.raises(NoPreferenceSignalError):
        select_all_successes(flags, seed=0)
