-- trajectory: the submitted run, column by column as core/trajectory.py (SCHEMA) defines it.
-- Purpose: the one place the SQL touches the file; naming every column makes a file that breaks
--          the contract (or a query that misspells a column) fail at bind time.
-- Grain:   one row per vehicle per simulation step, warm-up included.
-- Inputs:  trajectory_source (the run's Parquet file, registered by pipeline/kpis.py).
-- Params:  none.
SELECT
    time_step,
    id,
    x,
    y,
    speed,
    headway,
    leader_id,
    follower_id,
    leader_rel_speed,
    target_accel_with_noise_with_failsafe,
    target_accel_no_noise_no_failsafe,
    target_accel_with_noise_no_failsafe,
    target_accel_no_noise_with_failsafe,
    realized_accel,
    road_grade,
    edge_id,
    lane_id,
    distance,
    relative_position,
    vehicle_type,
    source_id,
    run_id
FROM trajectory_source
