"""LeRobot environments as goalbank sees them: one gymnasium-style env per slot, built and
pre/post-processed exactly as `lerobot-eval` builds them.

Each slot is LeRobot's own vector env of size one (`lerobot.envs.factory.make_env` on a
`PushtEnv` / `LiberoEnv` config). Observations go through `preprocess_observation` and the env
preprocessor (`make_env_pre_post_processors`), actions through the env postprocessor, in the
order `lerobot_eval.rollout` applies them. What is left for the policy adapter is the policy's
own pre/post-processor, which it owns. The wrapper adds the task text the way `rollout` looks
it up (`task_description`, then `task`), which gym-pusht lacks, and reports `info["success"]`
from gym's `is_success` (the final-info form after an auto-reset included).
"""

from __future__ import annotations

# numpy and torch are imported where they are used: listing LIBERO tasks (`goalbank tasks`)
# reaches `check_libero` through this module and must stay light.
import importlib.util
import os
from functools import partial
from pathlib import Path
from typing import Any

from goalbank.adapters.lerobot_envs.spec import LIBERO_SUITES, validate_options

from goalbank.errors import MissingDependencyError, TaskSpecError

#: The instruction goalbank gives PushT, which has none of its own.
PUSHT_TASK = "push the T-shaped block onto the T target"
LIBERO_ASSET_DIRS = (
    "articulated_objects",
    "stable_scanned_objects",
    "turbosquid_objects",
    "stable_hope_objects",
    "textures",
)
_LOCAL = ("suite", "task_id", "task_text")


def installed(module: str) -> bool:
    """Whether `module` can be imported (a seam for tests of the missing-LIBERO paths)."""
    return importlib.util.find_spec(module) is not None


def _libero_config_file() -> Path:
    return Path(os.environ.get("LIBERO_CONFIG_PATH", Path.home() / ".libero")) / "config.yaml"


def _read_simple_yaml(path: Path) -> dict[str, str]:
    """LIBERO's config.yaml is flat `key: value` lines; read it without a YAML dependency."""
    out = {}
    for line in path.read_text().splitlines():
        key, sep, value = line.partition(":")
        if sep and not line.startswith((" ", "#")):
            out[key.strip()] = value.strip().strip("'\"")
    return out


def check_libero() -> None:
    """Fail up front, before any rollout, when hf-libero or its assets are missing.

    Importing `libero.libero` without a config file blocks on `input()`, and missing assets
    otherwise surface deep inside MuJoCo; both are turned into one actionable error here.
    """
    if not installed("libero"):
        raise MissingDependencyError(
            "LIBERO environments need hf-libero, which is not installed",
            hint="pip install 'lerobot[libero]==0.6.1' (Linux only; brings hf-libero, robosuite, "
            "MuJoCo), then set MUJOCO_GL=egl on headless machines",
        )
    cfg_file = _libero_config_file()
    if not cfg_file.is_file():
        raise MissingDependencyError(
            f"LIBERO is installed but not configured: {cfg_file} does not exist",
            hint="LIBERO asks for its paths interactively on first import: run `python -c 'import "
            "libero.libero'` once in a terminal, or write that file with the keys benchmark_root, "
            "bddl_files, init_states, datasets and assets (set LIBERO_CONFIG_PATH to use another folder)",
        )
    cfg = _read_simple_yaml(cfg_file)
    missing = [k for k in ("bddl_files", "init_states", "assets") if not Path(cfg.get(k, "")).is_dir()]
    assets = Path(cfg.get("assets", ""))
    missing += [
        f"assets/{d}" for d in LIBERO_ASSET_DIRS if "assets" not in missing and not (assets / d).is_dir()
    ]
    if missing:
        raise MissingDependencyError(
            f"LIBERO's files are missing ({', '.join(missing)}; paths from {cfg_file})",
            hint="hf-libero downloads its assets from the Hugging Face hub on first use, which needs "
            "internet: run one LIBERO env on a machine with access, copy the assets folder here and "
            f"point `assets:` in {cfg_file} at it",
        )


class LeRobotEnv:
    """One LeRobot env slot with gymnasium's single-env API (reset(seed=), step(a))."""

    def __init__(self, options: dict[str, Any]) -> None:
        from goalbank.envs import quiet_simulator_import

        with quiet_simulator_import():
            from lerobot.envs.factory import make_env, make_env_config, make_env_pre_post_processors

        self.options = dict(options)
        suite = options["suite"]
        kwargs = {k: v for k, v in options.items() if k not in _LOCAL}
        if suite == "pusht":
            self.env_cfg = make_env_config("pusht", **kwargs)
        else:
            check_libero()
            self.env_cfg = make_env_config("libero", task=suite, task_ids=[options["task_id"]], **kwargs)
        with quiet_simulator_import():  # make_env imports gym_pusht (and pygame) itself
            envs = make_env(self.env_cfg, n_envs=1)
        self.vec = next(iter(next(iter(envs.values())).values()))
        self.env_pre, self.env_post = make_env_pre_post_processors(self.env_cfg, None)
        self.task_text = options.get("task_text") or self._env_task() or ""

    def _env_task(self) -> str | None:
        """The env's own instruction, looked up as lerobot_eval.rollout does."""
        for attr in ("task_description", "task"):
            try:
                value = self.vec.call(attr)
            except (AttributeError, NotImplementedError):
                continue
            if value and isinstance(value[0], str):
                return value[0]
        return None

    def _obs(self, raw: dict[str, Any]) -> dict[str, Any]:
        import torch
        from lerobot.envs.utils import preprocess_observation

        obs = preprocess_observation(raw)
        obs["task"] = [self.task_text]
        obs = self.env_pre(obs)
        out: dict[str, Any] = {
            k: v[0].detach().cpu().numpy()
            for k, v in obs.items()
            if k.startswith("observation.") and isinstance(v, torch.Tensor)
        }
        out["task"] = self.task_text
        return out

    def reset(self, *, seed: int | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
        if (
            seed is not None
            and self.options["suite"] in LIBERO_SUITES
            and self.options.get("init_states", True)
        ):
            # LeRobot's LiberoEnv walks its fixed initial states one per reset; goalbank defines an
            # episode by its seed alone, so the seed picks the state (init_state_id % 50 inside)
            self.vec.set_attr("init_state_id", [int(seed)])
        raw, _ = self.vec.reset(
            seed=[seed] if seed is not None else None, options={"lerobot_new_rollout": True}
        )
        return self._obs(raw), {}

    def step(self, action: Any) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        import numpy as np
        import torch

        a = torch.as_tensor(np.asarray(action, dtype=np.float32)).reshape(1, -1)
        a = self.env_post({"action": a})["action"]
        raw, reward, term, trunc, info = self.vec.step(np.asarray(a.detach().cpu().numpy()))
        return self._obs(raw), float(reward[0]), bool(term[0]), bool(trunc[0]), {"success": episode_success(info)}

    def close(self) -> None:
        self.vec.close()


def episode_success(info: dict[str, Any]) -> bool:
    """gym's `is_success`; after an auto-reset the episode's own value is in `final_info`."""
    import numpy as np

    final = info.get("final_info")
    if isinstance(final, dict) and "is_success" in final:
        return bool(np.asarray(final["is_success"]).reshape(-1)[0])
    if "is_success" in info:
        return bool(np.asarray(info["is_success"]).reshape(-1)[0])
    return False


def env_factory(spec: Any, options: dict[str, Any]) -> partial[LeRobotEnv]:
    """A picklable zero-arg factory; LIBERO's install and assets are checked here, up front."""
    problems = validate_options(options)
    if problems:
        where = getattr(spec, "path", "") or getattr(spec, "name", "task")
        raise TaskSpecError(
            f"{where}: {problems[0]}", hint="see adapters/lerobot_envs/spec.py for the options"
        )
    if not installed("lerobot"):
        raise MissingDependencyError(
            "LeRobot environments need lerobot", hint="pip install 'goalbank[lerobot]'"
        )
    if options["suite"] in LIBERO_SUITES:
        check_libero()
    elif not installed("gym_pusht"):
        raise MissingDependencyError("PushT needs gym-pusht", hint="pip install 'lerobot[pusht]==0.6.1'")
    opts = dict(options)
    if opts["suite"] == "pusht":
        opts.setdefault("task_text", PUSHT_TASK)
    return partial(LeRobotEnv, opts)
