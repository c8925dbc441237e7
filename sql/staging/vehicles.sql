-- vehicles: every measured vehicle with its type, how much of it was measured, and whether it
--           ever drove directly behind a CAV.
-- Purpose: the per-vehicle facts that fuel efficiency, the "local" fuel economy and lane-change
--          rates need; distance comes from the odometer so a ring's wrap-around does not matter.
--          vehicle_key is the 64-bit hash of the id that measured_samples stores instead of the
--          id; the id and type come from domain_crossings (every measured vehicle was inside the
--          domain). Should two ids of a run ever share a hash, the run fails here with an error
--          rather than merging two vehicles.
-- Grain:   one row per vehicle id present in measured_samples.
-- Inputs:  measured_samples, domain_crossings.
-- Params:  none.
WITH cav_keys AS (
    SELECT DISTINCT vehicle_key FROM measured_samples WHERE is_av
),
per_key AS (
    SELECT
        s.vehicle_key,
        count(*) AS n_samples,
        max(s.odometer) - min(s.odometer) AS distance_m,
        max(s.time_step) - min(s.time_step) AS measured_time_s,
        min(s.time_step) AS first_time_s,
        max(s.time_step) AS last_time_s,
        bool_or(c.vehicle_key IS NOT NULL) AS follows_cav
    FROM measured_samples AS s
    LEFT JOIN cav_keys AS c ON c.vehicle_key = s.leader_key
    GROUP BY s.vehicle_key
),
ids AS (
    SELECT vehicle_key, id, vehicle_type
    FROM domain_crossings
    QUALIFY CASE
        WHEN count(*) OVER (PARTITION BY vehicle_key) > 1
        THEN error('vehicle id ''' || id || ''' shares its 64-bit hash with another id of the run; rename it')
        ELSE true
    END
)
SELECT
    i.id,
    i.vehicle_type,
    p.n_samples,
    p.distance_m,
    p.measured_time_s,
    p.first_time_s,
    p.last_time_s,
    p.follows_cav,
    p.vehicle_key
FROM per_key AS p
JOIN ids AS i ON i.vehicle_key = p.vehicle_key
