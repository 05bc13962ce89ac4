"""Environment factories for a task's splits: used by rollouts, evaluation and the runtime alike.

A split's options are merged over the task's, then what the policy itself needs (its frame
size) over those, so a task spec never has to know which policy resolution it will run at.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator
from typing import Any

from goalbank.tasks import TaskSpec


@contextlib.contextmanager
def quiet_simulator_import() -> Iterator[None]:
    """Import a simulator without pygame's "pkg_resources is deprecated" warning: pygame (under
    minigrid and gym-pusht) prints it on import, which is noise for every user of the Python
    API and not ours to fix. Only that warning is silenced, only during the import."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="pkg_resources is deprecated")  # its category varies by setuptools
        yield


def env_options(spec: TaskSpec, split: str, adapter: Any = None) -> dict[str, Any]:
    """The environment options of `split`: task < split < policy requirements."""
    policy = adapter.env_options() if adapter is not None else {}
    return {**spec.env, **spec.split(split).options, **policy}


def env_factory(spec: TaskSpec, split: str, adapter: Any = None) -> Any:
    """A picklable zero-argument factory of the family's environment for `split`."""
    from goalbank.registry import get_family

    return get_family(spec.family).load("env")(spec, env_options(spec, split, adapter))
