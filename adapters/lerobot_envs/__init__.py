"""LeRobot environments (PushT, LIBERO) and task specs shared by the VLA families (a shared module, not a
family: it registers no `FAMILY`)."""
