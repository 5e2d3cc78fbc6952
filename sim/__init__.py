"""RACBOT-RT simulation: the robot's body, its disturbances, the camera, and
the lockstep runner that drives a controller against them on simulated time.

Nothing here reads a wall clock; physics steps at ``physics_rate_hz`` (1 kHz by
default) and every random source is seeded.
"""
