"""Environment options of the LeRobot task specs, checked without importing lerobot or torch.

`goalbank tasks` validates every shipped spec, including these, on machines without the
`lerobot` extra, so this module must stay import-light (standard library only).
"""

from __future__ import annotations

from typing import Any

#: LIBERO suites LeRobot's `LiberoEnv` knows; LIBERO-goal is the paper's benchmark.
LIBERO_SUITES = ("libero_goal", "libero_spatial", "libero_object", "libero_10", "libero_90")
SUITES = ("pusht", *LIBERO_SUITES)

#: option -> (type, suites it applies to, what it means)
OPTIONS: dict[str, tuple[type | tuple[type, ...], tuple[str, ...], str]] = {
    "suite": (str, SUITES, "which environment: pusht or a LIBERO suite"),
    "task_id": (int, LIBERO_SUITES, "task index inside the LIBERO suite (0-9 for libero_goal)"),
    "task_text": (str, SUITES, "instruction the env reports (PushT has none of its own)"),
    "episode_length": (int, SUITES, "the env's own time limit, in steps"),
    "obs_type": (str, SUITES, "observation type, e.g. pixels_agent_pos"),
    "observation_height": (int, LIBERO_SUITES, "camera height in pixels"),
    "observation_width": (int, LIBERO_SUITES, "camera width in pixels"),
    "camera_name": (str, LIBERO_SUITES, "comma-separated LIBERO cameras"),
    "control_mode": (str, LIBERO_SUITES, "relative or absolute"),
    "init_states": (bool, LIBERO_SUITES, "use LIBERO's fixed initial states"),
}


def validate_options(options: dict[str, Any]) -> list[str]:
    """Problems with one merged option table ([env] plus a split's options); empty if fine."""
    problems: list[str] = []
    suite = options.get("suite")
    if suite is None:
        return [f"missing option 'suite' (one of: {', '.join(SUITES)})"]
    if suite not in SUITES:
        return [f"unknown suite {suite!r} (one of: {', '.join(SUITES)})"]
    for key, value in options.items():
        if key not in OPTIONS:
            problems.append(f"unknown option {key!r} (allowed: {', '.join(OPTIONS)})")
            continue
        typ, suites, _ = OPTIONS[key]
        if suite not in suites:
            problems.append(f"option {key!r} does not apply to suite {suite!r}")
        elif not isinstance(value, typ) or (typ is int and isinstance(value, bool)):
            problems.append(f"option {key!r} must be {getattr(typ, '__name__', typ)}, got {value!r}")
    if problems:
        return problems
    if suite in LIBERO_SUITES and "task_id" not in options:
        problems.append(f"suite {suite!r} needs option 'task_id'")
    if "task_id" in options and not 0 <= options["task_id"] < (90 if suite == "libero_90" else 10):
        problems.append(f"task_id {options['task_id']} is out of range for {suite}")
    for key in ("episode_length", "observation_height", "observation_width"):
        if key in options and options[key] <= 0:
            problems.append(f"option {key!r} must be positive")
    if options.get("control_mode", "relative") not in ("relative", "absolute"):
        problems.append("control_mode must be 'relative' or 'absolute'")
    return problems


def preflight(spec: Any) -> None:
    """The family's up-front check (goalbank.registry.Family.preflight): a LIBERO task fails here,
    before the policy's weights are loaded, when hf-libero or its assets are missing. PushT needs
    nothing beyond the packages, so listing its tasks never imports the env module (numpy)."""
    suite = str({**getattr(spec, "env", {})}.get("suite", "pusht"))
    if suite.startswith("libero"):
        from goalbank.adapters.lerobot_envs.env import check_libero

        check_libero()
