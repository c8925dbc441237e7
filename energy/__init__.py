"""Vehicle energy models: the one source of truth for coefficients, formulas and unit constants.

- ``wavebench.energy.fuel_models``: the fitted polynomial fuel models (``pfm-v1/<class>``), per-row evaluation;
- ``wavebench.energy.distributions``: which model each vehicle of a run is (``fleet-mix-v1``, ``all-<class>``);
- ``wavebench.energy.units``: fuels and the single set of unit constants;
- ``wavebench.energy.coefficients``: the validated parameters read from ``energy/data/*.json``;
- ``wavebench.energy.duckdb``: the same functions registered as SQL functions on a DuckDB connection.

Documented in ``docs/energy-models.md``.
"""
