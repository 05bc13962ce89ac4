"""MineStudio GROOT behind the goalbank protocol: the goal is the latent z."""
