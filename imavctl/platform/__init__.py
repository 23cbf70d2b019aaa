"""What an agent sees of a drone: the Driver protocol and its implementations."""
