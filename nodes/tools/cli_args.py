"""Option parsing shared by the launcher and teleop."""

from __future__ import annotations

import math


def parse_finite_numbers(option: str, text: str, names: tuple[str, ...], error: type[Exception]) -> list[float]:
    """``text`` as ``len(names)`` comma-separated finite numbers; ``error`` names the bad component."""
    parts = text.split(",")
    if len(parts) != len(names):
        layout = ",".join(n.upper() for n in names)
        raise error(f"{option} {text!r} must be {layout} ({len(names)} comma-separated numbers)")
    values = []
    for name, part in zip(names, parts, strict=True):
        try:
            value = float(part)
        except ValueError:
            raise error(f"{option} {name}={part.strip()!r} is not a number") from None
        if not math.isfinite(value):
            raise error(f"{option} {name}={value} is not finite")
        values.append(value)
    return values
