-- leaderboard: runs of one scenario and distribution ranked by network fuel economy, each
--              compared with the scenario's baseline run.
-- Purpose: the paper's leaderboard: mpg change = 100 (mpg / baseline_mpg - 1) [%], fuel saved =
--          100 (1 - baseline_mpg / mpg) [%] (fuel per mile), throughput
--          and speed change = 100 (run - base) / base [%]; a run whose inflow or network speed
--          dropped by more than $drop_threshold_pct is flagged (it bought fuel with mobility).
--          If several runs are marked as baseline, the one with the smallest run_id is used;
--          without a baseline the comparisons are null.
-- Grain:   one row per run of run_kpis with scenario_id = $scenario_id and
--          distribution_id = $distribution_id, best mpg first.
-- Inputs:  run_kpis (one row per run and distribution: run_id, scenario_id, distribution_id,
--          controller, is_baseline, fuel_economy_mpg, throughput_veh_per_hour,
--          avg_speed_m_per_s, and any further summary columns, passed through).
-- Params:  $scenario_id, $distribution_id, $drop_threshold_pct [%] (10).
WITH runs AS (
    SELECT *
    FROM run_kpis
    WHERE scenario_id = $scenario_id
      AND distribution_id = $distribution_id
),
baseline AS (
    SELECT
        run_id AS baseline_run_id,
        fuel_economy_mpg AS baseline_mpg,
        throughput_veh_per_hour AS baseline_throughput,
        avg_speed_m_per_s AS baseline_speed
    FROM runs
    WHERE is_baseline
    ORDER BY run_id
    LIMIT 1
),
compared AS (
    SELECT
        r.*,
        b.baseline_run_id,
        100.0 * (r.fuel_economy_mpg / nullif(b.baseline_mpg, 0) - 1.0) AS mpg_change_pct,
        100.0 * (1.0 - b.baseline_mpg / nullif(r.fuel_economy_mpg, 0)) AS fuel_saved_pct,
        100.0 * (r.throughput_veh_per_hour - b.baseline_throughput) / nullif(b.baseline_throughput, 0)
            AS throughput_change_pct,
        100.0 * (r.avg_speed_m_per_s - b.baseline_speed) / nullif(b.baseline_speed, 0) AS speed_change_pct
    FROM runs AS r
    LEFT JOIN baseline AS b ON true
)
SELECT
    rank() OVER (ORDER BY fuel_economy_mpg DESC NULLS LAST) AS rank,
    *,
    throughput_change_pct < -$drop_threshold_pct AS inflow_drop,
    speed_change_pct < -$drop_threshold_pct AS speed_drop
FROM compared
ORDER BY rank, run_id
