-- measured_samples: the samples the KPIs measure, with the acceleration the energy models see.
-- Purpose: drop the warm-up, the end beyond the horizon and everything outside the measured
--          domain once, early, so every later relation reads only what it measures.
--          The road grade goes to the energy models in radians (atan of the file's rise over run).
--          The denoised acceleration is the first present of the noise-free commands, then the
--          realised one (schema DENOISED_ACCEL_PREFERENCE): sensor and actuator noise must not
--          inflate fuel.
--          No string is stored: the vehicle, its leader and the edge are 64-bit hashes of their
--          ids (vehicle_key, leader_key, edge_key), so this table is cheap to write and every
--          later join, grouping and sort works on integers. vehicles maps vehicle_key back to the
--          id and refuses a run in which two ids share a hash.
-- Grain:   one row per vehicle per step with $warmup_s <= time_step <= $t_max_s and
--          $x_min_m <= x <= $x_max_m.
-- Inputs:  trajectory.
-- Params:  $warmup_s [s], $t_max_s [s] end of the horizon, $x_min_m [m], $x_max_m [m].
SELECT
    hash(id) AS vehicle_key,
    coalesce(vehicle_type = 'av', false) AS is_av,
    time_step,
    x,
    speed,
    coalesce(target_accel_no_noise_with_failsafe, target_accel_no_noise_no_failsafe, realized_accel) AS accel,
    -- The energy models take the grade as an angle [rad]; road_grade is rise over run.
    atan(coalesce(road_grade, 0.0)) AS grade,
    headway,
    CASE WHEN leader_id IS NOT NULL THEN hash(leader_id) END AS leader_key,
    leader_rel_speed,
    lane_id,
    hash(edge_id) AS edge_key,
    coalesce(distance, x) AS odometer
FROM trajectory
WHERE time_step >= $warmup_s
  AND time_step <= $t_max_s
  AND x >= $x_min_m
  AND x <= $x_max_m
