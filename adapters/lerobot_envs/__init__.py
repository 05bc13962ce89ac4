"""LeRobot environments (PushT, LIBERO) and task specs shared by the VLA families."""
