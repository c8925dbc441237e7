-- energy_trace: fuel rate, power and feasibility of every measured sample under each energy model
--               a vehicle is given by some distribution.
-- Purpose: the energy trace of reference section 2. Keyed by energy model rather than by
--          distribution: a distribution gives each vehicle one model, and all distributions
--          together give a vehicle at most seven distinct ones, so evaluating per (sample, model)
--          serves every distribution (join vehicle_models on (id, model_id) for a distribution's
--          trace, as pipeline/sql/trajectory_energy.sql does). A view, so the long trace is never
--          stored and a reader pays only for the rows it keeps; the KPIs themselves evaluate every
--          model in one pass (vehicle_energy). All energy goes through the functions
--          energy.duckdb registers: no coefficient or unit constant is in SQL.
-- Grain:   one row per (model_id, vehicle id, time_step): measured_samples x the vehicle's models.
-- Inputs:  measured_samples, vehicle_models; functions wb_fuel_rate_gps, wb_power_w, wb_infeasible.
-- Params:  none.
WITH vehicle_model_set AS (
    SELECT DISTINCT vehicle_key, id, vehicle_type, model_id FROM vehicle_models
)
SELECT
    m.model_id,
    m.id,
    m.vehicle_type,
    s.time_step,
    s.x,
    s.speed,
    s.accel,
    wb_fuel_rate_gps(m.model_id, s.speed, s.accel, s.grade) AS fuel_rate_gps,
    wb_power_w(m.model_id, s.speed, s.accel, s.grade) AS power_w,
    wb_infeasible(m.model_id, s.speed, s.accel, s.grade) AS infeasible
FROM measured_samples AS s
JOIN vehicle_model_set AS m ON m.vehicle_key = s.vehicle_key
