-- vehicle_metrics: min / mean / max / std of space gap, time gap, speed and acceleration,
--                  for all measured vehicles and for CAVs.
-- Purpose: how the controlled vehicles drive compared with the traffic around them. Gaps only
--          exist with a leader; the time gap (headway / speed) only for a moving vehicle.
--          Acceleration is the denoised one the energy models see.
-- Grain:   one row per vehicle_group ('all', 'av').
-- Inputs:  measured_samples.
-- Params:  none.
WITH samples AS (
    SELECT headway, speed, accel,
           CASE WHEN speed > 0 THEN headway / speed END AS time_gap,
           is_av
    FROM measured_samples
),
stats AS (
    -- One pass for both groups: the grand total is 'all', the is_av = true subtotal is 'av'.
    SELECT
        CASE WHEN grouping(is_av) = 1 THEN 'all' WHEN is_av THEN 'av' END AS vehicle_group,
        count(speed) AS n_samples,
        min(headway) AS space_gap_min_m,
        avg(headway) AS space_gap_mean_m,
        max(headway) AS space_gap_max_m,
        stddev_pop(headway) AS space_gap_std_m,
        min(time_gap) AS time_gap_min_s,
        avg(time_gap) AS time_gap_mean_s,
        max(time_gap) AS time_gap_max_s,
        stddev_pop(time_gap) AS time_gap_std_s,
        min(speed) AS speed_min_m_per_s,
        avg(speed) AS speed_mean_m_per_s,
        max(speed) AS speed_max_m_per_s,
        stddev_pop(speed) AS speed_std_m_per_s,
        min(accel) AS accel_min_m_per_s2,
        avg(accel) AS accel_mean_m_per_s2,
        max(accel) AS accel_max_m_per_s2,
        stddev_pop(accel) AS accel_std_m_per_s2
    FROM samples
    GROUP BY GROUPING SETS ((), (is_av))
)
SELECT
    g.vehicle_group,
    coalesce(s.n_samples, 0) AS n_samples,
    s.* EXCLUDE (vehicle_group, n_samples)
FROM (VALUES ('all'), ('av')) AS g (vehicle_group)
LEFT JOIN stats AS s ON s.vehicle_group = g.vehicle_group
ORDER BY g.vehicle_group
