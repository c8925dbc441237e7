"""Unit constants every floor shares. Exact by definition; nothing here is fitted or configurable.

Fuel constants (grams per gallon, heating values) belong to the energy models and are read from
their data files by ``wavebench.energy.units``; the coefficient files repeat ``meters_per_mile``,
and the energy package checks that their value is this one.
"""

from __future__ import annotations

#: [m/mile] the international mile.
METERS_PER_MILE = 1609.344

#: [s/h] seconds per hour, for veh/h and gal/h.
SECONDS_PER_HOUR = 3600.0

