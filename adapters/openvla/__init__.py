"""OpenVLA-style discrete-action-token VLAs with a soft-prompt goal and exact log-probs.

It rolls out through LeRobot's envs (`goalbank.adapters.lerobot_envs`), like `smolvla`.
"""

from goalbank.registry import Family

FAMILY = Family(
    name="openvla",
    description="OpenVLA-style discrete-action-token VLA: soft prompt over the instruction span; exact "
    "log-probs at the 7 action-token positions (256 bins).",
    adapter="goalbank.adapters.openvla.adapter:load_adapter",
    env="goalbank.adapters.lerobot_envs.env:env_factory",
    tasks_package="goalbank.adapters.lerobot_envs",
    requires=("lerobot", "transformers"),
    extra="lerobot",
    weights="hub id (e.g. openvla/openvla-7b) or -O checkpoint=LOCAL_DIR",
    validate_env="goalbank.adapters.lerobot_envs.spec:validate_options",
    preflight="goalbank.adapters.lerobot_envs.spec:preflight",
)
