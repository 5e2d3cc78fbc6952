"""How the page writes numbers: rounded to a few places, with their units, never ``-0``.

Every number on the page's lines (answers, status, table, replay progress,
button labels) goes through :func:`quantity`; the commands the viewer sends
are written by :func:`position_call` and :func:`velocity_call`, as in
``blue/0 setPosition(-0.8 m, 0.6 m, 0.5 rad): accepted``.
"""

from __future__ import annotations

from typing import Sequence

POSE_UNITS = ("m", "m", "rad")
VELOCITY_UNITS = ("m/s", "rad/s")


def quantity(value: float, unit: str = "", decimals: int = 3, *, trim: bool = True) -> str:
    """``value`` rounded to ``decimals`` places, then its unit: ``quantity(0.49999999, "N·s")`` is ``0.5 N·s``.

    ``trim`` drops trailing zeros (lines written once); ``trim=False`` keeps
    every place, for lines that update live and should keep their width.
    """
    text = f"{round(value, decimals) + 0.0:.{decimals}f}"  # + 0.0 turns -0.0 into 0.0
    if trim and "." in text:
        text = text.rstrip("0").rstrip(".")
    return f"{text} {unit}" if unit else text


def quantities(values: Sequence[float], units: Sequence[str], decimals: int = 3, *, trim: bool = True) -> str:
    """Several quantities, comma-separated: ``-0.8 m, 0.6 m, 0.5 rad``."""
    return ", ".join(quantity(v, u, decimals, trim=trim) for v, u in zip(values, units, strict=True))


def position_call(x: float, y: float, h: float) -> str:
    return f"setPosition({quantities((x, y, h), POSE_UNITS)})"


def velocity_call(v: float, angle: float) -> str:
    return f"setVelocity({quantity(v, 'm/s')}, {quantity(angle, 'rad')})"
