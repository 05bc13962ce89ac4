"""The rollout thread policy: measured choice between thread counts, restored afterwards."""

from __future__ import annotations

import torch

from goalbank.threads import ThreadChooser, restored_threads


def test_with_worker_processes_only_one_thread_is_tried() -> None:
    assert ThreadChooser.for_rollouts(workers=2).candidates == (1,)


def test_probes_every_candidate_then_keeps_the_faster() -> None:
    chooser = ThreadChooser(candidates=(1, 4), probe_steps=3, reprobe_every=5)
    seconds = {1: 0.010, 4: 0.050}  # contended cores: one thread is faster
    seen = []
    for _ in range(6):
        n = chooser.next_threads()
        seen.append(n)
        chooser.record(n, seconds[n])
    assert seen == [1, 1, 1, 4, 4, 4]
    assert chooser.next_threads() == 1 and chooser.chosen == 1
    seconds = {1: 0.010, 4: 0.002}  # the load went away
    for _ in range(5):
        chooser.record(chooser.next_threads(), seconds[chooser.next_threads()])
    probes = []
    for _ in range(6):  # after reprobe_every steps it measures again
        n = chooser.next_threads()
        probes.append(n)
        chooser.record(n, seconds[n])
    assert probes == [1, 1, 1, 4, 4, 4] and chooser.next_threads() == 4


def test_collection_restores_the_thread_count() -> None:
    before = torch.get_num_threads()
    with restored_threads():
        torch.set_num_threads(1)
    assert torch.get_num_threads() == before
