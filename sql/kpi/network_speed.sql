-- network_speed: network speeds and total vehicle miles travelled in the measurement.
-- Purpose: two speeds, because they answer different questions: the time-mean of instantaneous
--          speeds (what a loop of probe samples sees) and total distance / total time (the
--          speed a traveller experiences, weighting fast stretches by the distance they cover).
-- Grain:   one row.
-- Inputs:  measured_samples, vehicles.
-- Params:  $meters_per_mile [m/mile].
SELECT
    (SELECT avg(speed) FROM measured_samples) AS avg_speed_m_per_s,
    sum(distance_m ORDER BY id) / nullif(sum(measured_time_s ORDER BY id), 0) AS distance_weighted_speed_m_per_s,
    coalesce(sum(distance_m ORDER BY id), 0) / $meters_per_mile AS vmt_miles,
    coalesce(sum(measured_time_s ORDER BY id), 0) / 3600.0 AS vehicle_hours
FROM vehicles
