"""The ground floor: what every package agrees on, importing nothing else of wavebench.

- ``wavebench.core.trajectory``: the trajectory contract (columns, types, precision, aliases);
- ``wavebench.core.scenarios``: the standard scenarios with versioned ids;
- ``wavebench.core.errors``: error classes with their HTTP status and the one error shape;
- ``wavebench.core.units``: unit constants shared by simulation, energy and KPIs.
"""
