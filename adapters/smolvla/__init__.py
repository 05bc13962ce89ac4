"""LeRobot SmolVLA with a soft-prompt goal and the flow-matching surrogate likelihood.

It rolls out through LeRobot's envs (`goalbank.adapters.lerobot_envs`), like `openvla`.
"""

from goalbank.registry import Family

FAMILY = Family(
    name="smolvla",
    description="LeRobot SmolVLA (flow matching): the goal is a soft prompt, the instruction's token "
    "embeddings (L, D); log-probs are the flow-matching surrogate.",
    adapter="goalbank.adapters.smolvla.adapter:load_adapter",
    env="goalbank.adapters.lerobot_envs.env:env_factory",
    tasks_package="goalbank.adapters.lerobot_envs",
    requires=("lerobot", "transformers"),
    extra="lerobot",
    weights="hub id (e.g. lerobot/smolvla_base) or -O checkpoint=LOCAL_DIR",
    validate_env="goalbank.adapters.lerobot_envs.spec:validate_options",
    preflight="goalbank.adapters.lerobot_envs.spec:preflight",
)
