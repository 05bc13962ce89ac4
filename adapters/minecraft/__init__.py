"""Minecraft shared pieces for the GROOT and STEVE-1 families: task specs, MinecraftSim collector, agent actions,
reference videos. A shared module, not a family: it registers no `FAMILY`."""
