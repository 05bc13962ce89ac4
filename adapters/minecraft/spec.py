"""The `[env]` schema of Minecraft task specs, checked without importing MineStudio.

`goalbank tasks` validates every shipped spec on machines without the extra, so this module
only needs the standard library. The keys map one-to-one onto MineStudio's MinecraftSim
arguments and callbacks (see `goalbank.adapters.minecraft.env.build_callbacks`).
"""

from __future__ import annotations

from typing import Any

# MineStudio's per-step statistics that RewardsCallback can count (human_survival_specs.py)
EVENTS = ("mine_block", "craft_item", "use_item", "kill_entity", "pickup", "break_item", "custom")


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _str_list(v: Any) -> bool:
    return isinstance(v, list) and all(isinstance(x, str) for x in v)


def _range(v: Any) -> bool:
    return isinstance(v, list) and len(v) == 2 and all(_is_num(x) for x in v) and v[0] <= v[1]


def _check_rewards(v: Any) -> list[str]:
    if not isinstance(v, list):
        return ["rewards must be a list of [[env.rewards]] tables"]
    problems = []
    for i, r in enumerate(v):
        where = f"rewards[{i}]"
        if not isinstance(r, dict):
            problems.append(f"{where} must be a table")
            continue
        missing = {"event", "objects", "reward", "max_reward_times"} - set(r)
        if missing:
            problems.append(f"{where} lacks {', '.join(sorted(missing))}")
            continue
        unknown = set(r) - {"event", "identity", "objects", "reward", "max_reward_times"}
        if unknown:
            problems.append(f"{where} has unknown key {sorted(unknown)[0]!r}")
        if r["event"] not in EVENTS:
            problems.append(f"{where}.event {r['event']!r} is not one of {', '.join(EVENTS)}")
        if not _str_list(r["objects"]) or not r["objects"]:
            problems.append(f"{where}.objects must be a non-empty list of item/entity names")
        if not _is_num(r["reward"]):
            problems.append(f"{where}.reward must be a number")
        if not _is_int(r["max_reward_times"]) or r["max_reward_times"] <= 0:
            problems.append(f"{where}.max_reward_times must be a positive integer (the cap)")
        if "identity" in r and not isinstance(r["identity"], str):
            problems.append(f"{where}.identity must be a string")
    identities = [reward_identity(r) for r in v if isinstance(r, dict)]
    if len(set(identities)) != len(identities):
        problems.append("rewards need distinct `identity` values (MineStudio caps payments per identity; "
                        "two rewards on the same event and objects need an explicit `identity` each)")
    return problems


def reward_identity(reward: dict[str, Any]) -> str:
    """The identity MineStudio caps a reward's payments by: the spec's, else its event and objects
    (what the env passes on, so the check and the env agree)."""
    objects = reward.get("objects")
    default = f"{reward.get('event')}:{','.join(objects)}" if _str_list(objects) else repr(objects)
    return str(reward.get("identity", default))


def _check_inventory(v: Any) -> list[str]:
    if not isinstance(v, list):
        return ["init_inventory must be a list of {slot, type, quantity} tables"]
    problems = []
    for i, item in enumerate(v):
        if not isinstance(item, dict) or not {"slot", "type", "quantity"} <= set(item):
            problems.append(f"init_inventory[{i}] must be {{ slot = 0, type = 'iron_axe', quantity = 1 }}")
            continue
        if not (_is_int(item["slot"]) and 0 <= item["slot"] <= 35) and item["slot"] != "random":
            problems.append(f"init_inventory[{i}].slot must be 0..35 or 'random'")
        if not isinstance(item["type"], str):
            problems.append(f"init_inventory[{i}].type must be an item name")
        if not (_is_int(item["quantity"]) and item["quantity"] > 0) and not isinstance(item["quantity"], str):
            problems.append(f"init_inventory[{i}].quantity must be a positive integer or 'random'")
    return problems


def _check_mobs(v: Any) -> list[str]:
    if not isinstance(v, list):
        return ["summon_mobs must be a list of {name, number, range_x, range_z} tables"]
    problems = []
    for i, m in enumerate(v):
        if not isinstance(m, dict) or not {"name", "number", "range_x", "range_z"} <= set(m):
            problems.append(f"summon_mobs[{i}] needs name, number, range_x and range_z")
            continue
        if not isinstance(m["name"], str) or not _is_int(m["number"]) or m["number"] <= 0:
            problems.append(f"summon_mobs[{i}]: name must be a string and number a positive integer")
        if not (_range(m["range_x"]) and _range(m["range_z"])):
            problems.append(f"summon_mobs[{i}]: range_x/range_z must be [low, high]")
    return problems


def _check_masked(v: Any) -> list[str]:
    if not isinstance(v, dict) or not all(isinstance(k, str) and _is_int(x) for k, x in v.items()):
        return ["masked_actions must map env action names to forced integer values, e.g. { inventory = 0 }"]
    return []


_CHECKS = {
    "init_commands": lambda v: [] if _str_list(v) else ["init_commands must be a list of strings"],
    "init_inventory": _check_inventory,
    "summon_mobs": _check_mobs,
    "biomes": lambda v: [] if _str_list(v) and v else ["biomes must be a non-empty list of biome names"],
    "random_tp_range": lambda v: (
        [] if _is_int(v) and v >= 0 else ["random_tp_range must be a non-negative integer"]
    ),
    "fast_reset": lambda v: [] if isinstance(v, bool) else ["fast_reset must be true or false"],
    "masked_actions": _check_masked,
    "success_reward": lambda v: [] if _is_num(v) else ["success_reward must be a number"],
    "rewards": _check_rewards,
    "obs_size": lambda v: (
        []
        if isinstance(v, list) and len(v) == 2 and all(_is_int(x) and x > 0 for x in v)
        else ["obs_size must be [height, width] (normally set by the policy, not the task)"]
    ),
    "world_seed": lambda v: [] if _is_int(v) and v >= 0 else ["world_seed must be a non-negative integer"],
}
OPTIONS = tuple(_CHECKS)
#: what each key does, in MineStudio's terms: docs/env-options.md lists exactly these (a test checks)
MEANINGS = {
    "init_commands": "list of str: chat commands run after each reset (e.g. `/time set day`), by MineStudio's CommandsCallback",
    "init_inventory": "list of { slot = 0..35 or 'random', type = item, quantity = int or 'random' }: items given after each reset (InitInventoryCallback)",
    "summon_mobs": "list of { name, number, range_x = [low, high], range_z = [low, high] }: mobs summoned around the player after each reset (SummonMobsCallback)",
    "biomes": "non-empty list of str: the spawn biome is the first; with `fast_reset`, one of them on every reset after the first",
    "random_tp_range": "int >= 0, default 1000: `fast_reset` teleports within ±range/2 blocks in x and z",
    "fast_reset": "bool, default false: after the first reset, kill the player, clear mobs and items, reset time and weather and teleport to one of `biomes` instead of regenerating the world (FastResetCallback)",
    "masked_actions": "table of action name = int: actions forced on every step (e.g. { inventory = 0 }; MaskActionsCallback)",
    "success_reward": "number, default 1: an episode succeeds when its return reaches this",
    "rewards": "list of { event, objects, reward, max_reward_times, identity (optional) }: RewardsCallback's payments; event is one of "
               + ", ".join(EVENTS) + "; identities must be distinct (payments are capped per identity)",
    "obs_size": "[height, width] of positive ints: the frame size (normally set by the policy: GROOT 224x224, STEVE-1 128x128)",
    "world_seed": "int >= 0: the world seed of every episode, in place of the episode's own seed",
}  # fmt: skip


def validate_options(options: dict[str, Any]) -> list[str]:
    """Problems with one split's merged Minecraft options (empty when valid)."""
    problems = []
    for key, value in options.items():
        check = _CHECKS.get(key)
        if check is None:
            problems.append(f"unknown option {key!r} (allowed: {', '.join(OPTIONS)})")
        else:
            problems.extend(check(value))
    return problems
