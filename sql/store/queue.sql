-- The durable local queue: SQS semantics (visibility timeout, receive count, dead-letter) in SQLite.
-- Grain: one row per message in `messages`; one row per dead-lettered message in `dead_letters`.
-- Parameters are bound by name (:name); nothing is formatted into these strings.

-- name: schema
CREATE TABLE IF NOT EXISTS messages (
    message_id    TEXT PRIMARY KEY,
    body          TEXT NOT NULL,
    sent_at       REAL NOT NULL,      -- [s] unix time
    visible_at    REAL NOT NULL,      -- [s] unix time the message may be received again
    receive_count INTEGER NOT NULL DEFAULT 0,
    receipt       TEXT,               -- handle of the latest receive; changes on every receive
    priority      INTEGER NOT NULL DEFAULT 0  -- lower first: S3 events 0, the pipeline's own jobs later
);
CREATE INDEX IF NOT EXISTS messages_visible ON messages (visible_at);
CREATE TABLE IF NOT EXISTS dead_letters (
    message_id    TEXT PRIMARY KEY,
    body          TEXT NOT NULL,
    sent_at       REAL NOT NULL,
    receive_count INTEGER NOT NULL,
    dead_at       REAL NOT NULL
);

-- name: send
INSERT INTO messages (message_id, body, sent_at, visible_at, priority)
VALUES (:message_id, :body, :now, :visible_at, :priority);

-- name: columns
SELECT name FROM pragma_table_info('messages');

-- name: exhausted
SELECT message_id FROM messages WHERE visible_at <= :now AND receive_count >= :max_receives;

-- name: bury
INSERT OR REPLACE INTO dead_letters (message_id, body, sent_at, receive_count, dead_at)
SELECT message_id, body, sent_at, receive_count, :now FROM messages WHERE message_id = :message_id;

-- name: forget
DELETE FROM messages WHERE message_id = :message_id;

-- name: visible
SELECT message_id FROM messages WHERE visible_at <= :now ORDER BY priority, sent_at, message_id LIMIT :limit;

-- name: lease
UPDATE messages SET visible_at = :visible_at, receive_count = receive_count + 1, receipt = :receipt
WHERE message_id = :message_id
RETURNING message_id, body, receive_count, receipt;

-- name: delete
DELETE FROM messages WHERE receipt = :receipt;

-- name: change_visibility
UPDATE messages SET visible_at = :visible_at WHERE receipt = :receipt;

-- name: counts
SELECT
    (SELECT count(*) FROM messages WHERE visible_at <= :now) AS visible,
    (SELECT count(*) FROM messages WHERE visible_at > :now) AS in_flight,
    (SELECT count(*) FROM dead_letters) AS dead;

-- name: dead_letters
SELECT message_id, body, receive_count, dead_at FROM dead_letters ORDER BY dead_at;
