"""Flight event kinds: one code <-> name table, built from the ``bee_msgs/FlightEvent`` constants.

Names are the constants in lower case (``FlightEvent.PERCH_START`` <-> ``"perch_start"``): what the
cores emit (``FlightManager``, the contact model), what records and reports show.
"""
from __future__ import annotations

from bee_msgs.msg import FlightEvent

# the generated class keeps its constants on the metaclass (read-only properties)
CODES: dict[str, int] = {name.lower(): int(getattr(FlightEvent, name)) for name in dir(type(FlightEvent))
                         if name.isupper() and not name.startswith("_")
                         and isinstance(getattr(FlightEvent, name, None), int)}
NAMES: dict[int, str] = {code: name for name, code in CODES.items()}


def name_of(code: int) -> str:
    """Event name of a FlightEvent kind code (its number as text when unknown)."""
    return NAMES.get(int(code), str(code))
