"""MineStudio STEVE-1 behind the goalbank protocol: the goal is a 512-d MineCLIP-space embedding."""
