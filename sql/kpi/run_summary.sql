-- run_summary: the headline KPIs of one run, per distribution.
-- Purpose: the shape of a leaderboard row (run_kpis without the run's metadata): distribution
--          dependent figures from fuel_economy and percent_infeasible, the rest shared.
-- Grain:   one row per distribution in energy_distributions, in its order.
-- Inputs:  energy_distributions, fuel_economy, percent_infeasible, throughput, network_speed,
--          safety, lane_changes.
-- Params:  none.
SELECT
    f.distribution_id,
    f.fuel_economy_mpg,
    f.local_fuel_economy_mpg,
    f.vehicles_counted,
    f.cavs_counted,
    f.cavs_counted / nullif(f.vehicles_counted, 0) AS measured_penetration,
    f.local_vehicles_counted,
    i.percent_infeasible,
    t.throughput_veh_per_hour,
    t.vehicles_entered,
    n.avg_speed_m_per_s,
    n.distance_weighted_speed_m_per_s,
    n.vmt_miles,
    s.safety_rate_pct,
    s.worst_safety_value_m,
    l.lane_changes_per_100_veh
FROM (SELECT distribution_id, row_number() OVER () AS position FROM energy_distributions) AS d
JOIN fuel_economy AS f ON f.distribution_id = d.distribution_id
JOIN percent_infeasible AS i ON i.distribution_id = d.distribution_id
CROSS JOIN throughput AS t
CROSS JOIN network_speed AS n
CROSS JOIN safety AS s
CROSS JOIN lane_changes AS l
ORDER BY d.position
