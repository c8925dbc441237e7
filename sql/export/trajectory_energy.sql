-- trajectory_energy: every trajectory row with its energy under one vehicle distribution.
-- Purpose: the stored per-sample result behind the `trajectories` Glue table (cross-run queries
--          in Athena); part of the query version, since it is stored.
-- Grain:   one row per (vehicle id, time_step) of the converted trajectory; energy columns are
--          null outside the measured window (warm-up, outside the domain), as in the KPIs.
-- Inputs:  trajectory_source (the converted Parquet), measured_samples (its denoised `accel`)
--          and vehicle_models, left on the connection by wavebench.pipeline.kpis.compute_kpis;
--          energy only through the functions wavebench.energy.duckdb registers, evaluated once per measured sample for
--          the one model the distribution gives its vehicle.
-- Params:  $distribution_id the distribution whose vehicle-to-model assignment is used.

SELECT
    t.*,
    m.distribution_id,
    m.model_id,
    CASE WHEN s.vehicle_key IS NOT NULL THEN wb_fuel_rate_gps(m.model_id, s.speed, s.accel, s.grade) END AS fuel_rate_gps,
    CASE WHEN s.vehicle_key IS NOT NULL THEN wb_power_w(m.model_id, s.speed, s.accel, s.grade) END AS power_w,
    CASE WHEN s.vehicle_key IS NOT NULL THEN wb_infeasible(m.model_id, s.speed, s.accel, s.grade) END AS infeasible
FROM trajectory_source AS t
LEFT JOIN vehicle_models AS m ON m.id = t.id AND m.distribution_id = $distribution_id
LEFT JOIN measured_samples AS s ON s.vehicle_key = hash(t.id) AND s.time_step = t.time_step
