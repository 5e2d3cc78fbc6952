"""RACBOT-RT simulation: the robot's body, its disturbances, the camera, the
lockstep runner that drives a controller against them on simulated time, and
the field of many robots (``field``) that ``racbot field`` serves over Zenoh.

Nothing here reads a wall clock but ``field_node``, the field's real-time edge;
physics steps at ``physics_rate_hz`` (1 kHz by default) and every random source
is seeded.
"""
