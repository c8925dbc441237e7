-- domain_crossings: when each vehicle was first and last inside the measured domain.
-- Purpose: entries and exits for throughput and per-minute inflow/outflow. Uses the whole run
--          (warm-up included) so that a vehicle already inside at the end of the warm-up is
--          recognised as such rather than counted as entering. Also the one place that keeps a
--          vehicle's id and type next to its vehicle_key (the hash measured_samples stores).
-- Grain:   one row per vehicle that was ever inside $x_min_m <= x <= $x_max_m.
-- Inputs:  trajectory.
-- Params:  $x_min_m [m], $x_max_m [m].
SELECT
    id,
    hash(id) AS vehicle_key,
    coalesce(any_value(vehicle_type), 'human') AS vehicle_type,
    min(time_step) AS entry_time_s,
    max(time_step) AS exit_time_s
FROM trajectory
WHERE x >= $x_min_m
  AND x <= $x_max_m
GROUP BY id
