"""Policy families by name (PEFT-style registry), found through entry points.

A family is one package (a folder under adapters/, or a third-party distribution) whose
`FAMILY` names its adapter factory, its environment factory and its shipped task specs. Every
family, built-in or not, is declared the same way, in the entry-point group
`goalbank.adapters`:

    [project.entry-points."goalbank.adapters"]
    toy = "goalbank.adapters.toy:FAMILY"

A family names its code as "module:attribute" strings, so listing families imports only each
package's light `__init__` (never torch or a simulator). A plug-in that fails to load is kept
as a `BrokenPlugin`: listings show it with its error and asking for it by name raises that
error, so it never vanishes silently and never breaks the other families.
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

from goalbank.errors import GoalbankError, MissingDependencyError, NotFoundError


@dataclass(frozen=True)
class Family:
    """A policy family: how to build its adapter and its environments, and what it needs."""

    name: str
    description: str
    adapter: str  # "module:callable(spec, **options) -> PolicyAdapter"
    env: str  # "module:callable(spec, options) -> picklable zero-arg env factory"
    tasks_package: str | None = None  # package whose `tasks/` folder holds shipped specs
    requires: tuple[str, ...] = ()  # importable modules the family needs
    extra: str | None = None  # pip extra that installs them
    weights: str = "none"  # what weights it needs and where they come from
    # "module:callable(options) -> list[str]": problems with one merged option table. It runs
    # whenever a task spec is read, so it must import neither torch nor the simulator.
    validate_env: str | None = None
    defaults: dict[str, Any] = field(default_factory=dict)
    # "module:callable(spec) -> None": raises when the environment cannot run on this machine
    # (a simulator engine not installed), so tuning fails before loading weights or rolling out
    preflight: str | None = None
    # "module:callable(**options) -> picklable zero-arg env factory" of composite missions, whose
    # info reports `subtask_status` (goalbank.runtime.missions); None: no missions
    missions: str | None = None

    def check_ready(self, spec: Any) -> None:
        """Fail at once, with what to install, if this family's environment cannot run here."""
        self.require()
        check = self.load("preflight")
        if check is not None:
            check(spec)

    def problems(self, spec: Any = None) -> list[str]:
        """What stops this family from running here (packages, then its preflight), for
        listings that report rather than fail."""
        missing = self.missing()
        if missing or not self.preflight:
            return missing
        try:
            self.check_ready(spec)
        except GoalbankError as e:
            return [e.message]
        return []

    def build_adapter(self, spec: Any = None, options: dict[str, Any] | None = None) -> Any:
        """The family's adapter for `spec`, built with `options` (`-O key=value`).

        The only way goalbank builds an adapter: it stamps the options on the adapter
        (`PolicyAdapter.build_options`), so whatever the adapter tunes records them and
        evaluation rebuilds the same policy without the caller repeating a flag."""
        from goalbank.protocol import build_placed

        factory = self.load("adapter")
        factory = getattr(factory, "__wrapped__", factory)  # @reports_build_options already places
        return build_placed(factory, spec, dict(options or {}))

    def missing(self) -> list[str]:
        return [m for m in self.requires if importlib.util.find_spec(m.split(".")[0]) is None]

    def require(self) -> None:
        missing = self.missing()
        if missing:
            extra = (
                f"pip install 'goalbank[{self.extra}]'" if self.extra else f"pip install {' '.join(missing)}"
            )
            raise MissingDependencyError(
                f"the {self.name!r} adapter needs {', '.join(missing)}, which is not installed",
                hint=f"install it with: {extra} (see the README section for {self.name})",
            )

    def load(self, which: str) -> Any:
        target = {
            "adapter": self.adapter,
            "env": self.env,
            "validate_env": self.validate_env,
            "preflight": self.preflight,
            "missions": self.missions,
        }[which]
        if target is None:
            return None
        if which in ("adapter", "env", "missions"):
            self.require()
        module, _, attr = target.partition(":")
        return getattr(importlib.import_module(module), attr)

    def tasks_dir(self) -> Path | None:
        if not self.tasks_package:
            return None
        spec = importlib.util.find_spec(self.tasks_package)
        if spec is None or not spec.submodule_search_locations:
            return None
        path = Path(next(iter(spec.submodule_search_locations))) / "tasks"
        return path if path.is_dir() else None


ENTRY_POINT_GROUP = "goalbank.adapters"


@dataclass(frozen=True)
class BrokenPlugin:
    """An entry point of `goalbank.adapters` that did not yield a usable `Family`."""

    name: str  # the entry point's name (the family it was meant to register)
    target: str  # "module:attribute" it points at
    distribution: str | None  # the installed package that declares it
    error: str  # what went wrong, e.g. "ModuleNotFoundError: No module named 'foo'"

    def as_error(self) -> GoalbankError:
        where = f" (declared by the package {self.distribution!r})" if self.distribution else ""
        return GoalbankError(
            f"adapter {self.name!r} is installed but broken{where}: {self.target} did not load ({self.error})",
            hint="fix or reinstall that package, or uninstall it (`goalbank adapters` lists every plug-in)",
        )


@dataclass(frozen=True)
class Discovery:
    """What the entry points yielded: usable families by name, and the plug-ins that failed."""

    families: dict[str, Family]
    broken: tuple[BrokenPlugin, ...]
    packages: dict[str, str | None]  # family name -> the distribution that declares it


def _distribution_name(ep: metadata.EntryPoint) -> str | None:
    dist = getattr(ep, "dist", None)
    return dist.metadata["Name"] if dist is not None else None


def _entry_points() -> list[metadata.EntryPoint]:
    """Every `goalbank.adapters` entry point of every distribution on `sys.path`, in path order.

    Unlike `metadata.entry_points()`, a distribution found twice contributes both copies: the
    `goalbank.egg-info` a wheel build leaves in a source checkout shadows the installed
    metadata whenever the checkout is the working directory, and a stale copy must not hide
    the families the installed one declares. Identical copies collapse."""
    seen: set[tuple[str, str]] = set()
    found = []
    for dist in metadata.distributions():
        for ep in dist.entry_points.select(group=ENTRY_POINT_GROUP):
            if (ep.name, ep.value) not in seen:
                seen.add((ep.name, ep.value))
                found.append(ep)
    return found


def _load_entry_point(ep: metadata.EntryPoint) -> Family | str:
    """The entry point's `Family`, or why it is not one (any exception a plug-in raises at
    import counts: a broken plug-in must not break listing)."""
    try:
        obj = ep.load()
    except Exception as e:
        return f"{type(e).__name__}: {e}"
    if not isinstance(obj, Family):
        return f"it resolves to {type(obj).__name__}, not a goalbank.registry.Family"
    if obj.name != ep.name:
        return f"the entry point is named {ep.name!r} but its Family is named {obj.name!r}"
    return obj


@functools.cache
def discover() -> Discovery:
    """Load every `goalbank.adapters` entry point once per process (see `refresh`).

    Two entry points that claim one name keep the first (in `sys.path` order); the other is
    reported as broken rather than silently shadowing it."""
    found: dict[str, Family] = {}
    owners: dict[str, str] = {}
    packages: dict[str, str | None] = {}
    broken: list[BrokenPlugin] = []
    for ep in _entry_points():
        result = _load_entry_point(ep)
        if isinstance(result, Family) and result.name in found and found[result.name] != result:
            result = f"the name {result.name!r} is already registered by {owners[result.name]}"
        if isinstance(result, str):
            broken.append(BrokenPlugin(ep.name, ep.value, _distribution_name(ep), result))
        elif result.name not in found:
            found[result.name] = result
            packages[result.name] = _distribution_name(ep)
            owners[result.name] = f"{ep.value} (package {packages[result.name]!r})"
    return Discovery(found, tuple(broken), packages)


def refresh() -> None:
    """Forget what `discover` found, e.g. after installing a plug-in in a running process."""
    discover.cache_clear()


def families() -> dict[str, Family]:
    """Every usable family, by name (built-ins and third-party ones alike)."""
    return dict(discover().families)


def broken_plugins() -> tuple[BrokenPlugin, ...]:
    """The entry points that failed to load, with their errors (for listings to report)."""
    return discover().broken


def get_family(name: str) -> Family:
    found = discover()
    if name in found.families:
        return found.families[name]
    for plugin in found.broken:
        if plugin.name == name:
            raise plugin.as_error()
    if not found.families:
        raise NotFoundError(
            f"unknown adapter {name!r}: no adapter families are registered",
            hint="families are found through the `goalbank.adapters` entry points of installed "
            "packages; install goalbank (pip install -e .) so its own are registered",
        )
    raise NotFoundError(
        f"unknown adapter {name!r}",
        hint=f"registered adapters: {', '.join(sorted(found.families))} (see `goalbank adapters`)",
    )
