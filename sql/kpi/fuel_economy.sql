-- fuel_economy: network fuel economy (the primary KPI) and its local variant, per distribution.
-- Purpose: network mpg = total miles / total gallons over counted vehicles: a ratio of sums,
--          not the mean of per-vehicle mpg (which over-weights short, cheap trips). The local
--          variant keeps only CAVs and vehicles that drove directly behind a CAV at some
--          measured sample: the traffic a controller acts on first.
-- Order:   the sums run in vehicle id order, so the result does not depend on the order in which
--          parallel threads produced vehicle_energy's rows (floating-point addition is not
--          associative): re-processing a run gives the same bits.
-- Grain:   one row per distribution in energy_distributions.
-- Inputs:  energy_distributions, vehicle_energy.
-- Params:  none.
SELECT
    d.distribution_id,
    sum(e.miles ORDER BY e.id) FILTER (WHERE e.counted) / nullif(sum(e.gallons ORDER BY e.id) FILTER (WHERE e.counted), 0)
        AS fuel_economy_mpg,
    sum(e.miles ORDER BY e.id) FILTER (WHERE e.counted AND (e.vehicle_type = 'av' OR e.follows_cav))
        / nullif(sum(e.gallons ORDER BY e.id) FILTER (WHERE e.counted AND (e.vehicle_type = 'av' OR e.follows_cav)), 0)
        AS local_fuel_economy_mpg,
    count(e.id) FILTER (WHERE e.counted) AS vehicles_counted,
    count(e.id) FILTER (WHERE e.counted AND e.vehicle_type = 'av') AS cavs_counted,
    count(e.id) FILTER (WHERE e.counted AND (e.vehicle_type = 'av' OR e.follows_cav)) AS local_vehicles_counted,
    coalesce(sum(e.miles ORDER BY e.id) FILTER (WHERE e.counted), 0) AS counted_miles,
    coalesce(sum(e.gallons ORDER BY e.id) FILTER (WHERE e.counted), 0) AS counted_gallons
FROM energy_distributions AS d
LEFT JOIN vehicle_energy AS e ON e.distribution_id = d.distribution_id
GROUP BY d.distribution_id
