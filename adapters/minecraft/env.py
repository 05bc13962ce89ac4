"""The Minecraft collector's environment: MineStudio's `MinecraftSim` with the task's callbacks.

`MinecraftTaskEnv` is the gymnasium-style env goalbank's rollout engine steps (in-process or in
worker processes). It keeps what PGT needs and MineStudio's recorder does not: the frame at the
policy's own resolution (`obs["image"]`, uint8, stored losslessly by goalbank.records), the
agent-format action and the task reward. MineStudio's `RecordCallback`/`MineGenerator` keep
640x360 h264 video instead, which is lossy and the wrong size for log-probs.

Everything that shapes an episode comes from the task spec's `[env]` (spec.py) and is built
into MineStudio's own callbacks by `build_callbacks`.
"""

from __future__ import annotations

import random
from functools import partial
from typing import Any

import numpy as np
from goalbank.adapters.minecraft.engine import require_simulator
from goalbank.adapters.minecraft.spec import reward_identity

from goalbank.errors import TaskSpecError

NOOP = {"buttons": 0, "camera": 60}  # MinecraftSim.noop_action() in agent format


def build_callbacks(options: dict[str, Any]) -> list[Any]:
    """MineStudio callbacks for one split's options, in an order that matters:

    * MaskActionsCallback acts before each step (forces e.g. `inventory = 0`);
    * FastResetCallback decides at reset whether to regenerate the world or teleport;
    * Commands, SummonMobs and InitInventory set the scene after reset;
    * RewardsCallback goes last so its baseline counts are taken *after* the scene is set
      (items handed out by /give never count as a pickup).
    """
    from minestudio.simulator.callbacks import (
        CommandsCallback,
        FastResetCallback,
        InitInventoryCallback,
        MaskActionsCallback,
        RewardsCallback,
        SummonMobsCallback,
    )

    callbacks: list[Any] = []
    if options.get("masked_actions"):
        callbacks.append(MaskActionsCallback(**options["masked_actions"]))
    if options.get("fast_reset"):
        callbacks.append(
            FastResetCallback(
                biomes=options.get("biomes", ["plains"]), random_tp_range=options.get("random_tp_range", 1000)
            )
        )
    if options.get("init_commands"):
        callbacks.append(CommandsCallback(list(options["init_commands"])))
    if options.get("summon_mobs"):
        callbacks.append(SummonMobsCallback([dict(m) for m in options["summon_mobs"]]))
    if options.get("init_inventory"):
        callbacks.append(InitInventoryCallback([dict(i) for i in options["init_inventory"]]))
    rewards = [
        {
            "event": r["event"],
            "identity": reward_identity(r),
            "objects": list(r["objects"]),
            "reward": float(r["reward"]),
            "max_reward_times": int(r["max_reward_times"]),
        }
        for r in options.get("rewards", [])
    ]
    callbacks.append(RewardsCallback(rewards))
    return callbacks


class MinecraftTaskEnv:
    """One Minecraft episode stream for a task split; the Java engine starts at the first reset.

    Seeds: the episode seed becomes the world seed (unless the spec fixes `world_seed`) and
    seeds the randomness MineStudio's callbacks draw (mob placement, 'random' inventory
    slots). The spawn biome is the spec's first biome, or, with `fast_reset = true`, one of
    `biomes` picked by MineStudio's FastResetCallback on every reset after the first.
    """

    def __init__(
        self,
        options: dict[str, Any],
        max_steps: int,
        obs_size: tuple[int, int] = (224, 224),
        success_reward: float = 1.0,
    ) -> None:
        self.options = dict(options)
        self.max_steps = int(max_steps)
        self.obs_size = (int(obs_size[0]), int(obs_size[1]))
        self.success_reward = float(options.get("success_reward", success_reward))
        self.sim: Any = None
        self.t = 0
        self.ret = 0.0

    def _make_sim(self, seed: int) -> Any:
        require_simulator()  # never let MineStudio's check_engine prompt on stdin or exit(0)
        from minestudio.simulator import MinecraftSim

        biomes = self.options.get("biomes") or [None]
        return MinecraftSim(
            action_type="agent",
            obs_size=self.obs_size,
            seed=seed,
            preferred_spawn_biome=biomes[0],
            callbacks=build_callbacks(self.options),
        )

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        seed = int(self.options.get("world_seed", seed if seed is not None else 0))
        if self.sim is None:
            self.sim = self._make_sim(seed)
        else:
            self.sim.env.seed(seed)  # applies at the next hard reset
        random.seed(seed)  # InitInventoryCallback draws 'random' slots from Python's RNG
        self.sim.np_random = np.random.default_rng(seed)  # SummonMobs / FastReset draw from it
        obs, _info = self.sim.reset()
        self.t, self.ret = 0, 0.0
        return {"image": np.asarray(obs["image"], dtype=np.uint8)}, {}

    def step(self, action: dict[str, Any]) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        # MinecraftSim.step pops the agent keys off the dict it is given: pass a copy
        agent = {k: np.asarray(v).reshape(1) for k, v in action.items()}
        obs, reward, terminated, truncated, _info = self.sim.step(dict(agent))
        self.t += 1
        self.ret += float(reward)
        truncated = bool(truncated) or self.t >= self.max_steps
        info = {"success": self.ret >= self.success_reward, "return": self.ret}
        return (
            {"image": np.asarray(obs["image"], dtype=np.uint8)},
            float(reward),
            bool(terminated),
            truncated,
            info,
        )

    def close(self) -> None:
        if self.sim is not None:
            self.sim.close()
            self.sim = None


def env_factory(spec: Any, options: dict[str, Any]) -> partial[MinecraftTaskEnv]:
    """A picklable factory for worker processes; `obs_size` comes from the policy (env_options)."""
    opts = dict(options)
    obs_size = tuple(opts.pop("obs_size", (224, 224)))
    if not opts.get("rewards") and getattr(spec, "ranking", "reward") == "reward":
        raise TaskSpecError(
            f"task {getattr(spec, 'name', '?')} has no [[env.rewards]] to rank rollouts by",
            hint='add a reward entry, or set ranking = "human" for a task people label',
        )
    return partial(MinecraftTaskEnv, opts, spec.max_steps if spec is not None else 600, obs_size)
