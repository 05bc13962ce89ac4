"""LeRobot SmolVLA with a soft-prompt goal and the flow-matching surrogate likelihood."""
