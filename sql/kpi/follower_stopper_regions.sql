-- follower_stopper_regions: share of CAV samples in each region of the FollowerStopper command.
-- Purpose: where in the FollowerStopper's piecewise law (Stern et al. 2018) the CAVs spend their
--          time. With dv- = min(leader speed - own speed, 0), the boundaries are
--          dx_k = dx_k0 + dv-^2 / (2 d_k); region 1: gap <= dx_1 (command 0, stop),
--          2: gap <= dx_2 (creep towards the leader's speed), 3: gap <= dx_3 (blend towards the
--          desired speed), 4: above dx_3 or no leader (desired speed).
-- Grain:   one row per region (always four rows).
-- Inputs:  measured_samples.
-- Params:  $fs_dx10_m, $fs_dx20_m, $fs_dx30_m [m] boundaries at dv- = 0;
--          $fs_d1_mps2, $fs_d2_mps2, $fs_d3_mps2 [m/s^2] deceleration of each boundary.
WITH cav AS (
    SELECT
        headway AS gap,
        least(coalesce(leader_rel_speed, 0.0), 0.0) AS dv_minus
    FROM measured_samples
    WHERE is_av
),
classified AS (
    SELECT
        CASE
            WHEN gap IS NULL THEN 4
            WHEN gap <= $fs_dx10_m + dv_minus * dv_minus / (2.0 * $fs_d1_mps2) THEN 1
            WHEN gap <= $fs_dx20_m + dv_minus * dv_minus / (2.0 * $fs_d2_mps2) THEN 2
            WHEN gap <= $fs_dx30_m + dv_minus * dv_minus / (2.0 * $fs_d3_mps2) THEN 3
            ELSE 4
        END AS region
    FROM cav
),
regions AS (
    SELECT * FROM (VALUES
        (1, 'gap <= dx1'),
        (2, 'dx1 < gap <= dx2'),
        (3, 'dx2 < gap <= dx3'),
        (4, 'gap > dx3 or no leader')
    ) AS r (region, label)
)
SELECT
    r.region,
    r.label,
    count(c.region) AS samples,
    100.0 * count(c.region) / nullif(sum(count(c.region)) OVER (), 0) AS share_pct
FROM regions AS r
LEFT JOIN classified AS c ON c.region = r.region
GROUP BY r.region, r.label
ORDER BY r.region
