-- energy_profile_samples: the measured samples in each vehicle's time order, with one
--                         distribution's power and cumulative energy and whether the vehicle
--                         changed lane since its previous measured sample.
-- Purpose: input of the by-time and by-distance profiles, which plot one distribution (the
--          runner binds the primary one, fleet-mix-v1), and of lane_changes. Everything that
--          depends on a vehicle's previous samples is computed here, in one window over
--          (vehicle, time): that sort is the most expensive step of a run, so it happens once,
--          on the integer vehicle_key and with no more columns than its readers use.
--          Power is evaluated only for that distribution's model of each vehicle. A lane change
--          is a lane index that differs from the previous measured sample's while the vehicle
--          stays on the same edge (lane indices restart on a new edge).
-- Grain:   one row per (vehicle, time_step) of measured_samples; the vehicle as its vehicle_key.
-- Inputs:  measured_samples, vehicle_models; function wb_power_w.
-- Params:  $distribution_id, $dt_s [s] the run's step (run_extent).
WITH sample_power AS (
    -- Only what the window and the profiles read goes through the sort.
    SELECT
        m.vehicle_key,
        s.time_step,
        s.x,
        s.speed,
        s.accel,
        s.lane_id,
        s.edge_key,
        wb_power_w(m.model_id, s.speed, s.accel, s.grade) AS power_w
    FROM measured_samples AS s
    JOIN vehicle_models AS m ON m.vehicle_key = s.vehicle_key
    WHERE m.distribution_id = $distribution_id
)
SELECT
    vehicle_key,
    time_step,
    x,
    speed,
    accel,
    power_w,
    -- Energy used before this sample: the sample's own step lies ahead of it.
    coalesce(sum(power_w) OVER (w ROWS BETWEEN UNBOUNDED PRECEDING AND 1 PRECEDING), 0.0) * $dt_s
        AS cumulative_energy_j,
    coalesce(lag(lane_id) OVER w IS NOT NULL
             AND lag(edge_key) OVER w = edge_key
             AND lane_id <> lag(lane_id) OVER w, false) AS lane_change
FROM sample_power
WINDOW w AS (PARTITION BY vehicle_key ORDER BY time_step)
