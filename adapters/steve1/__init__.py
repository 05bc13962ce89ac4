"""MineStudio STEVE-1 behind the goalbank protocol: the goal is a 512-d MineCLIP-space embedding.

It acts in GROOT's environment and runs the same Minecraft task specs.
"""

from goalbank.registry import Family

FAMILY = Family(
    name="steve1",
    description="Minecraft: MineStudio's STEVE-1 (text/video via MineCLIP); the goal is the 512-d "
    "MineCLIP-space embedding, with classifier-free guidance.",
    adapter="goalbank.adapters.steve1.adapter:load_adapter",
    env="goalbank.adapters.minecraft.env:env_factory",
    tasks_package="goalbank.adapters.minecraft",
    requires=("minestudio", "x_transformers", "av"),
    extra="minecraft",
    weights="hub id CraftJarvis/MineStudio_STEVE-1.official, or -O checkpoint=LOCAL_DIR",
    validate_env="goalbank.adapters.minecraft.spec:validate_options",
    preflight="goalbank.adapters.minecraft.engine:require_simulator",
)
