"""MineStudio GROOT behind the goalbank protocol: the goal is the latent z.

GROOT and STEVE-1 act in the same MinecraftSim and share the task specs of
`goalbank.adapters.minecraft` (a task names GROOT by default; `--adapter steve1` swaps it).
"""

from goalbank.registry import Family

FAMILY = Family(
    name="groot",
    description="Minecraft: MineStudio's GROOT (video-conditioned); the goal is its latent z (hiddim, 1024).",
    adapter="goalbank.adapters.groot.adapter:load_adapter",
    env="goalbank.adapters.minecraft.env:env_factory",
    tasks_package="goalbank.adapters.minecraft",
    requires=("minestudio", "timm", "av"),
    extra="minecraft",
    weights="hub id CraftJarvis/MineStudio_GROOT.18w_EMA, or -O checkpoint=LOCAL_DIR",
    validate_env="goalbank.adapters.minecraft.spec:validate_options",
    preflight="goalbank.adapters.minecraft.engine:require_simulator",
)
