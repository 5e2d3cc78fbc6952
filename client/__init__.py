"""RACBOT-RT client side: the command-line interface (``racbot``).

The networked client library and the wire contract arrive with the Zenoh
protocol; today this package holds the CLI that runs the lockstep scenarios.
"""
