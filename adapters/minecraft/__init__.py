"""Minecraft shared pieces for the GROOT and STEVE-1 families: task specs, MinecraftSim collector, agent actions."""
