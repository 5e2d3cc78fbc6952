"""RACBOT-RT robot-side controller: the paper's Fig. 1, sans-I/O.

One control tick (``Controller.tick(now_s, encoder_counts, vision, commands)``)::

     commands ──► planner ──► reference (x_r, y_r, h_r, v_r, ω_r)
                                 │
   vision ──► estimator ──► pose q ──► pose error q_e (eq. 9)
   (EKF,        ▲                        │
    latency     │                        ▼
    compensated)│               kinematic controller (Kanayama, eqs. 10-11)
                │               + terminal posture regulator near the goal
                │                        │
                │               output limiter (speed, acceleration, field edge)
                │                        │ (v_d, ω_d)
   encoders ────┴── wheel speeds ──► adaptive velocity control (MRAC, eqs. 12-13)
                                         │ (F, M)
                                         ▼
                                 torque allocation (eqs. 1-2) ──► (τ_left, τ_right)

Modules, one per block: ``planner``, ``geometry`` (pose error, wrap),
``kinematic`` (with the ``OutputLimiter``), ``adaptive``, ``allocation``, ``estimator``; ``controller``
wires them and owns the command state machine; ``config`` holds the
parameters; ``drive`` is the interface to the wheels.  None of these reads a
clock, touches the network or imports a codec or a viewer: time and data are
passed in.  The robot process's edge is here too, and is where the clock and
the network live: ``node`` (Zenoh), ``loop`` (the real-time schedule),
``field_drive`` (wheels on a ``racbot field``) and ``timebase`` (other
machines' clocks).
"""
