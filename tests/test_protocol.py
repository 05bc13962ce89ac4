"""The adapter protocol's own rules: recurrent state is never reset by accident."""

from __future__ import annotations

from typing import Any

import pytest

from goalbank.protocol import PolicyAdapter


class _Base(PolicyAdapter):
    """An abstract intermediate class (no `name`): allowed to leave reset_state to subclasses."""

    goal_shape = (2,)

    def modules(self) -> list:
        return []

    def initial_goal(self, prompt: dict[str, Any]) -> Any:
        return None

    def preprocess(self, obs: Any) -> dict:
        return {}

    def initial_state(self, batch_size: int) -> Any:
        return None

    def act(self, obs: Any, state: Any, goal: Any, generators: Any) -> Any:
        return None

    def env_action(self, actions: Any, index: int) -> Any:
        return 0

    def log_probs(self, batch: Any, goal: Any, features: Any = None) -> Any:
        return None


def test_a_recurrent_adapter_without_reset_state_is_refused() -> None:
    with pytest.raises(TypeError, match=r"must implement reset_state .* or declare `stateless = True`"):

        class Forgetful(_Base):  # the class statement itself must fail
            name = "forgetful"


def test_declared_stateless_or_implemented_reset_is_accepted() -> None:
    class FeedForward(_Base):
        name = "feed_forward"
        stateless = True

    class Recurrent(_Base):
        name = "recurrent"

        def reset_state(self, state: Any, index: int) -> Any:
            return "reset"

    assert Recurrent().reset_state(None, 0) == "reset"
    assert FeedForward().reset_state("kept", 0) == "kept"


def test_identity_reports_build_options() -> None:
    from goalbank.adapters.toy.adapter import ToyAdapter

    from goalbank.registry import get_family

    adapter = get_family("toy").build_adapter(None, {"seed": 3})
    ident = adapter.identity()
    assert ident["adapter"] == "toy" and ident["adapter_options"] == {"seed": 3}
    assert ident["adapter_config"]["seed"] == 3 and ident["policy_fingerprint"] == adapter.fingerprint
    assert ToyAdapter().identity()["adapter_options"] == {}
