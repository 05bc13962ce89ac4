"""The rollout thread policy: measured choice between thread counts, restored afterwards."""

from __future__ import annotations

import torch

from goalbank.threads import ThreadChooser, deterministic_kernels, restored_threads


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


def _index_backward() -> torch.Tensor:
    """The gradient of indexing with repeated rows: how a tuning epoch spreads each distinct
    frame's features back over the steps that saw it."""
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(3000, 128, generator=gen, requires_grad=True)
    rows = torch.randint(0, 3000, (20000,), generator=gen)
    w = torch.randn(20000, 128, generator=gen)
    (x[rows] * w).sum().backward()
    return x.grad


def test_deterministic_kernels_give_identical_gradients_and_restore_the_flag() -> None:
    with restored_threads():
        torch.set_num_threads(2)  # with one thread the atomics never race
        before = torch.are_deterministic_algorithms_enabled()
        with deterministic_kernels():
            grads = [_index_backward() for _ in range(6)]
        assert all(torch.equal(grads[0], g) for g in grads[1:])
        assert torch.are_deterministic_algorithms_enabled() == before


def test_tuning_epochs_run_with_deterministic_kernels(monkeypatch) -> None:
    """Issue 18's three-round run diverged between runs from a 1e-4 drift in one tune's loss."""
    from goalbank.adapters.toy.adapter import ToyAdapter
    from goalbank.adapters.toy.env import env_factory

    import goalbank.optimize as optimize
    from goalbank.config import TuneConfig
    from goalbank.pairs import select_success
    from goalbank.pools import SerialEnvPool
    from goalbank.rollout import collect

    seen: list[bool] = []
    loss = optimize.preference_loss

    def spy(*args, **kwargs):
        seen.append(torch.are_deterministic_algorithms_enabled())
        return loss(*args, **kwargs)

    monkeypatch.setattr(optimize, "preference_loss", spy)
    adapter, prompt = ToyAdapter(), torch.tensor([0.45, 0.2, 0, 0, 0, 0, 0, 0])
    trajs, _ = collect(adapter, SerialEnvPool(env_factory(None, {"length": 11, "slip": 0.25}), 8), prompt,
                       list(range(60)), max_steps=20, scenario="train", goal_ref="prompt", salt="t")
    pairs = select_success([t.success for t in trajs], 20, seed=0)
    optimize.optimize_goal(adapter, trajs, pairs, prompt, TuneConfig.resolve(adapter, overrides={"epochs": 3}))
    assert seen and all(seen)
    assert not torch.are_deterministic_algorithms_enabled()
