-- The catalog: a cache of the store's run state for fast reads; rebuildable from the store.
-- Grain: `runs` one row per run; `run_kpis` one row per run and vehicle distribution;
-- `baselines` one row per scenario. Parameters are bound by name (:name).

-- name: schema
CREATE TABLE IF NOT EXISTS runs (
    run_id         TEXT PRIMARY KEY,
    scenario_id    TEXT NOT NULL,
    status         TEXT NOT NULL,
    metadata       TEXT NOT NULL,     -- RunMetadata JSON
    reasons        TEXT NOT NULL,     -- JSON list of Problem dicts
    summary        TEXT,              -- KPI summary JSON once done
    energy_version TEXT,
    query_version  TEXT,
    tables         TEXT NOT NULL,     -- JSON list of result table names
    attempts       INTEGER NOT NULL,
    created_at     TEXT NOT NULL,     -- ISO 8601 UTC
    updated_at     TEXT NOT NULL,
    status_etag    TEXT,              -- ETag of the status object this row was read from
    reproduction   TEXT               -- JSON of the re-simulation check, or NULL before one
);
CREATE INDEX IF NOT EXISTS runs_scenario ON runs (scenario_id, created_at);
CREATE TABLE IF NOT EXISTS run_kpis (
    run_id          TEXT NOT NULL,
    distribution_id TEXT NOT NULL,
    row             TEXT NOT NULL,    -- JSON of one run_kpis row: the columns of wavebench.pipeline.kpi_columns
    entry_id        TEXT,             -- the row's entry_id and fuel_economy_mpg [mpg] again, so that the
    fleet_mpg       REAL,             -- agreement across distributions reads them without parsing the row
    PRIMARY KEY (run_id, distribution_id)
);
CREATE TABLE IF NOT EXISTS baselines (
    scenario_id TEXT PRIMARY KEY,
    run_id      TEXT NOT NULL
);
-- A counter per scenario that moves whenever what its leaderboard ranks changes: a done run (its
-- row, KPI rows, versions, reproduction), a run becoming or ceasing to be done, its baseline. The
-- leaderboard's cache is validated against it, so queued and processing states, which every
-- upload writes, do not re-render the leaderboard.
CREATE TABLE IF NOT EXISTS ranking_revisions (
    scenario_id TEXT PRIMARY KEY NOT NULL,
    revision    INTEGER NOT NULL
);
CREATE TRIGGER IF NOT EXISTS ranking_run_inserted AFTER INSERT ON runs WHEN NEW.status = 'done' BEGIN
    INSERT INTO ranking_revisions (scenario_id, revision) VALUES (NEW.scenario_id, 1)
    ON CONFLICT (scenario_id) DO UPDATE SET revision = revision + 1;
END;
CREATE TRIGGER IF NOT EXISTS ranking_run_updated AFTER UPDATE ON runs
WHEN NEW.status = 'done' OR OLD.status = 'done' BEGIN
    INSERT INTO ranking_revisions (scenario_id, revision) VALUES (NEW.scenario_id, 1)
    ON CONFLICT (scenario_id) DO UPDATE SET revision = revision + 1;
END;
CREATE TRIGGER IF NOT EXISTS ranking_run_deleted AFTER DELETE ON runs WHEN OLD.status = 'done' BEGIN
    INSERT INTO ranking_revisions (scenario_id, revision) VALUES (OLD.scenario_id, 1)
    ON CONFLICT (scenario_id) DO UPDATE SET revision = revision + 1;
END;
CREATE TRIGGER IF NOT EXISTS ranking_kpis_inserted AFTER INSERT ON run_kpis
WHEN (SELECT scenario_id FROM runs WHERE run_id = NEW.run_id) IS NOT NULL BEGIN
    INSERT INTO ranking_revisions (scenario_id, revision) VALUES ((SELECT scenario_id FROM runs WHERE run_id = NEW.run_id), 1)
    ON CONFLICT (scenario_id) DO UPDATE SET revision = revision + 1;
END;
CREATE TRIGGER IF NOT EXISTS ranking_kpis_deleted AFTER DELETE ON run_kpis
WHEN (SELECT scenario_id FROM runs WHERE run_id = OLD.run_id) IS NOT NULL BEGIN
    INSERT INTO ranking_revisions (scenario_id, revision) VALUES ((SELECT scenario_id FROM runs WHERE run_id = OLD.run_id), 1)
    ON CONFLICT (scenario_id) DO UPDATE SET revision = revision + 1;
END;
CREATE TRIGGER IF NOT EXISTS ranking_baseline_inserted AFTER INSERT ON baselines BEGIN
    INSERT INTO ranking_revisions (scenario_id, revision) VALUES (NEW.scenario_id, 1)
    ON CONFLICT (scenario_id) DO UPDATE SET revision = revision + 1;
END;
CREATE TRIGGER IF NOT EXISTS ranking_baseline_updated AFTER UPDATE ON baselines BEGIN
    INSERT INTO ranking_revisions (scenario_id, revision) VALUES (NEW.scenario_id, 1)
    ON CONFLICT (scenario_id) DO UPDATE SET revision = revision + 1;
END;
CREATE TRIGGER IF NOT EXISTS ranking_baseline_deleted AFTER DELETE ON baselines BEGIN
    INSERT INTO ranking_revisions (scenario_id, revision) VALUES (OLD.scenario_id, 1)
    ON CONFLICT (scenario_id) DO UPDATE SET revision = revision + 1;
END;

-- name: upsert_run
INSERT INTO runs (run_id, scenario_id, status, metadata, reasons, summary, energy_version, query_version,
                  tables, attempts, created_at, updated_at, status_etag, reproduction)
VALUES (:run_id, :scenario_id, :status, :metadata, :reasons, :summary, :energy_version, :query_version,
        :tables, :attempts, :created_at, :updated_at, :status_etag, :reproduction)
ON CONFLICT (run_id) DO UPDATE SET
    status = excluded.status, metadata = excluded.metadata, reasons = excluded.reasons,
    summary = excluded.summary, energy_version = excluded.energy_version,
    query_version = excluded.query_version, tables = excluded.tables, attempts = excluded.attempts,
    updated_at = excluded.updated_at, status_etag = excluded.status_etag, reproduction = excluded.reproduction;

-- name: columns
-- The runs table's columns (a catalog file from before a column was added gets it added).
SELECT name FROM pragma_table_info('runs');

-- name: kpi_columns
SELECT name FROM pragma_table_info('run_kpis');

-- name: add_kpi_copies
-- A catalog from before run_kpis kept entry_id and fleet_mpg beside the row: add and fill them.
ALTER TABLE run_kpis ADD COLUMN entry_id TEXT;
ALTER TABLE run_kpis ADD COLUMN fleet_mpg REAL;
UPDATE run_kpis SET entry_id = json_extract(row, '$.entry_id'), fleet_mpg = json_extract(row, '$.fuel_economy_mpg');

-- name: has_kpis
SELECT 1 FROM run_kpis WHERE run_id = :run_id LIMIT 1;

-- name: delete_kpis
DELETE FROM run_kpis WHERE run_id = :run_id;

-- name: insert_kpi
INSERT OR REPLACE INTO run_kpis (run_id, distribution_id, row, entry_id, fleet_mpg)
VALUES (:run_id, :distribution_id, :row, :entry_id, :fleet_mpg);

-- name: get_run
SELECT r.*, (b.run_id IS NOT NULL) AS is_baseline
FROM runs r LEFT JOIN baselines b ON b.scenario_id = r.scenario_id AND b.run_id = r.run_id
WHERE r.run_id = :run_id;

-- name: list_runs
SELECT r.*, (b.run_id IS NOT NULL) AS is_baseline
FROM runs r LEFT JOIN baselines b ON b.scenario_id = r.scenario_id AND b.run_id = r.run_id
WHERE (:scenario_id IS NULL OR r.scenario_id = :scenario_id) AND (:status IS NULL OR r.status = :status)
ORDER BY r.created_at DESC, r.run_id DESC
LIMIT :limit;

-- name: kpi_rows
SELECT k.row, r.metadata, r.energy_version, r.query_version, r.reproduction, (b.run_id IS NOT NULL) AS is_baseline
FROM run_kpis k
JOIN runs r ON r.run_id = k.run_id
LEFT JOIN baselines b ON b.scenario_id = r.scenario_id AND b.run_id = r.run_id
WHERE r.scenario_id = :scenario_id AND r.status = 'done' AND k.distribution_id = :distribution_id
ORDER BY r.created_at, r.run_id;

-- name: fleet_mpg_values
-- The fleet mpg of every current, done run of a scenario under every distribution, from the copies
-- beside the rows (no JSON parsed): what the agreement across energy models ranks by. Runs of
-- another energy-model or query version are left out, as the leaderboard leaves them out.
SELECT k.distribution_id, COALESCE(k.entry_id, k.run_id) AS entry_id, k.fleet_mpg
FROM run_kpis k
JOIN runs r ON r.run_id = k.run_id
WHERE r.scenario_id = :scenario_id AND r.status = 'done' AND k.fleet_mpg IS NOT NULL
  AND r.energy_version = :energy_version AND r.query_version = :query_version;

-- name: seed_runs
-- Live runs (queued, processing or done) of one entry with one seed, oldest first.
SELECT run_id, status, created_at FROM runs
WHERE scenario_id = :scenario_id AND json_extract(metadata, '$.entry_id') = :entry_id
  AND json_extract(metadata, '$.seed') = :seed AND status IN ('queued', 'processing', 'done')
ORDER BY created_at, run_id;

-- name: entry_runs
-- Every run of one entry, whatever its status, oldest first.
SELECT r.*, (b.run_id IS NOT NULL) AS is_baseline
FROM runs r LEFT JOIN baselines b ON b.scenario_id = r.scenario_id AND b.run_id = r.run_id
WHERE json_extract(r.metadata, '$.entry_id') = :entry_id
ORDER BY r.created_at, r.run_id;

-- name: counts_by_scenario
SELECT scenario_id, count(*) AS n_runs, sum(status = 'done') AS n_done FROM runs GROUP BY scenario_id;

-- name: etags
SELECT run_id, status_etag FROM runs;

-- name: get_baseline
SELECT run_id FROM baselines WHERE scenario_id = :scenario_id;

-- name: set_baseline
INSERT INTO baselines (scenario_id, run_id) VALUES (:scenario_id, :run_id)
ON CONFLICT (scenario_id) DO UPDATE SET run_id = excluded.run_id;

-- name: clear_baseline
DELETE FROM baselines WHERE scenario_id = :scenario_id;

-- name: delete_run
DELETE FROM runs WHERE run_id = :run_id;

-- name: delete_run_baseline
DELETE FROM baselines WHERE run_id = :run_id;

-- name: clear
DELETE FROM run_kpis; DELETE FROM baselines; DELETE FROM runs;

-- name: swap_in
-- The rows of a rebuilt catalog attached as `fresh` replace all of these, in one transaction the
-- caller opens. Statements separated by semicolons, run one by one.
DELETE FROM run_kpis; DELETE FROM baselines; DELETE FROM runs;
INSERT INTO runs (run_id, scenario_id, status, metadata, reasons, summary, energy_version, query_version, tables,
                  attempts, created_at, updated_at, status_etag, reproduction)
    SELECT run_id, scenario_id, status, metadata, reasons, summary, energy_version, query_version, tables,
           attempts, created_at, updated_at, status_etag, reproduction FROM fresh.runs;
INSERT INTO run_kpis (run_id, distribution_id, row) SELECT run_id, distribution_id, row FROM fresh.run_kpis;
INSERT INTO baselines (scenario_id, run_id) SELECT scenario_id, run_id FROM fresh.baselines;

-- name: ranking_revision
SELECT revision FROM ranking_revisions WHERE scenario_id = :scenario_id;

-- name: data_version
-- Changes whenever another connection (a worker process) commits to the file; this
-- connection's own writes show in sqlite3's total_changes instead.
PRAGMA data_version;
