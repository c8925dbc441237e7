-- vehicle_energy: distance, fuel and fuel economy of each measured vehicle, per distribution.
-- Purpose: per-vehicle fuel efficiency (reference section 2). Fuel [g] is the fuel rate times the
--          run's step summed over every measured sample but the vehicle's last (a left Riemann
--          sum over exactly the span the odometer distance covers, so a vehicle at constant speed
--          gets its model's mpg at that speed). One pass over measured_samples evaluates every
--          energy model at once (wb_sample_energy: one struct field per model id) and sums per
--          vehicle; the per-model sums are then unpivoted to (vehicle, model) rows and handed to
--          every distribution that gives the vehicle that model. A vehicle counts towards network
--          fuel economy only with more than $min_distance_m travelled and more than $min_samples
--          samples inside the measurement, so vehicles that barely entered do not dominate.
--          Gallons go through wb_gallons_per_gram so diesel and gasoline convert correctly.
-- Grain:   one row per (distribution_id, vehicle id).
-- Inputs:  measured_samples, vehicle_models, vehicles; functions wb_sample_energy,
--          wb_fuel_rate_gps (the last sample's, per model), wb_gallons_per_gram.
-- Params:  $dt_s [s] the run's step (run_extent), $min_distance_m [m], $min_samples [-],
--          $meters_per_mile [m/mile].
WITH staged AS (
    -- a_max of the models that use it several times (the 2023 form), once per sample and model,
    -- in a projection of its own: 2-3x faster than inlining it into every use.
    SELECT vehicle_key, time_step, speed, accel, grade, wb_sample_max_accel(speed, grade) AS amax
    FROM measured_samples
),
sample_energy AS (
    SELECT vehicle_key, time_step, speed, accel, grade, wb_sample_energy(speed, accel, grade, amax) AS e
    FROM staged
),
per_vehicle AS (
    -- COLUMNS(e.*) expands to one aggregate pair per model, named after the model id. The last
    -- sample's fuel is taken out afterwards from its speed and acceleration (two arg_max for
    -- the vehicle rather than one per model).
    SELECT
        vehicle_key,
        arg_max(speed, time_step) AS last_speed,
        arg_max(accel, time_step) AS last_accel,
        arg_max(grade, time_step) AS last_grade,
        struct_pack(
            fuel_rate_sum_gps := sum(COLUMNS(e.*).fuel_rate_gps),
            infeasible_samples := count_if(COLUMNS(e.*).infeasible)
        )
    FROM sample_energy
    GROUP BY vehicle_key
),
per_model AS (
    UNPIVOT per_vehicle ON COLUMNS(* EXCLUDE (vehicle_key, last_speed, last_accel, last_grade)) INTO NAME model_id VALUE energy
),
gallons AS (
    SELECT
        vehicle_key,
        model_id,
        fuel_g,
        fuel_g * wb_gallons_per_gram(model_id) AS gallons,
        infeasible_samples
    FROM (
        SELECT
            vehicle_key,
            model_id,
            (energy.fuel_rate_sum_gps - wb_fuel_rate_gps(model_id, last_speed, last_accel, last_grade)) * $dt_s AS fuel_g,
            energy.infeasible_samples AS infeasible_samples
        FROM per_model
    )
)
SELECT
    m.distribution_id,
    v.id,
    v.vehicle_type,
    m.model_id,
    v.n_samples,
    v.distance_m,
    v.distance_m / $meters_per_mile AS miles,
    g.fuel_g,
    g.gallons,
    (v.distance_m / $meters_per_mile) / nullif(g.gallons, 0) AS mpg,
    g.infeasible_samples,
    v.follows_cav,
    (v.distance_m > $min_distance_m AND v.n_samples > $min_samples) AS counted
FROM vehicle_models AS m
JOIN gallons AS g ON g.vehicle_key = m.vehicle_key AND g.model_id = m.model_id
JOIN vehicles AS v ON v.vehicle_key = m.vehicle_key
