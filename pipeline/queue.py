"""Message queues with SQS semantics: a durable SQLite queue (embedded default) or SQS itself.

A received message stays hidden for a visibility timeout and comes back unless deleted, so a
worker that dies mid-run loses nothing; a message received ``max_receives`` times without being
deleted moves to the dead-letter table (SQS: the RedrivePolicy does this on AWS's side).
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from wavebench.sql import statements


@dataclass(frozen=True)
class Message:
    """A received message: id, receipt handle (for delete), body and how often it was received."""

    message_id: str
    receipt: str
    body: str
    receive_count: int


def connect_sqlite(path: Path) -> sqlite3.Connection:
    """A connection for a SQLite file shared between processes (WAL, waits on locks up to 30 s)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    con = sqlite3.connect(path, timeout=30.0, isolation_level=None, check_same_thread=False)
    con.execute("PRAGMA journal_mode=WAL")
    con.execute("PRAGMA synchronous=NORMAL")
    con.row_factory = sqlite3.Row
    return con


class LocalQueue:
    """SQS-like queue in a SQLite file.

    Args:
        path: the SQLite file (created if missing); its contents survive restarts.
        max_receives: receives after which an undeleted message is dead-lettered.
        poll_interval_s: [s] how often a waiting receive re-checks for messages sent by other
            processes; sends from this process wake it at once.
        arn: the queue's name in events (``eventSourceARN``).
    """

    remote = False

    def __init__(self, path: Path, *, max_receives: int = 5, poll_interval_s: float = 0.25,
                 arn: str = "arn:aws:sqs:us-east-1:000000000000:wavebench-local") -> None:
        self.path = Path(path)
        self.max_receives = max_receives
        self.poll_interval_s = poll_interval_s
        self.arn = arn
        self._sql = statements("store/queue.sql")
        self._con = connect_sqlite(self.path)
        self._con.executescript(self._sql["schema"])
        if "priority" not in {r["name"] for r in self._con.execute(self._sql["columns"])}:
            # a queue file from an older version
            self._con.execute("ALTER TABLE messages ADD COLUMN priority INTEGER NOT NULL DEFAULT 0")
        self._lock = threading.Lock()
        self._sent = threading.Condition()

    def send(self, body: str, *, delay_s: float = 0.0, priority: int = 0) -> str:
        """Enqueue a message; returns its id. Visible messages are received lowest ``priority`` first."""
        message_id = str(uuid.uuid4())
        now = time.time()
        with self._lock:
            self._con.execute(self._sql["send"], {"message_id": message_id, "body": body, "now": now,
                                                  "visible_at": now + delay_s, "priority": int(priority)})
        with self._sent:
            self._sent.notify_all()
        return message_id

    def receive(self, max_messages: int = 1, *, wait_s: float = 0.0, visibility_s: float = 300.0) -> list[Message]:
        """Up to ``max_messages`` visible messages, hidden for ``visibility_s`` [s].

        Waits at most ``wait_s`` [s] for one to arrive (long polling).
        """
        deadline = time.monotonic() + wait_s
        while True:
            got = self._lease(max_messages, visibility_s)
            remaining = deadline - time.monotonic()
            if got or remaining <= 0:
                return got
            with self._sent:
                self._sent.wait(min(remaining, self.poll_interval_s))

    def _lease(self, limit: int, visibility_s: float) -> list[Message]:
        now = time.time()
        with self._lock:
            self._con.execute("BEGIN IMMEDIATE")
            try:
                for row in self._con.execute(self._sql["exhausted"], {"now": now, "max_receives": self.max_receives}).fetchall():
                    self._con.execute(self._sql["bury"], {"now": now, "message_id": row["message_id"]})
                    self._con.execute(self._sql["forget"], {"message_id": row["message_id"]})
                out = []
                for row in self._con.execute(self._sql["visible"], {"now": now, "limit": limit}).fetchall():
                    leased = self._con.execute(self._sql["lease"], {
                        "visible_at": now + visibility_s, "receipt": uuid.uuid4().hex,
                        "message_id": row["message_id"]}).fetchone()
                    out.append(Message(leased["message_id"], leased["receipt"], leased["body"], leased["receive_count"]))
                self._con.execute("COMMIT")
            except BaseException:
                if self._con.in_transaction:  # SQLite may have rolled back already (a full disk)
                    self._con.execute("ROLLBACK")
                raise
        return out

    def delete(self, receipt: str) -> None:
        """Delete a received message (it was handled)."""
        with self._lock:
            self._con.execute(self._sql["delete"], {"receipt": receipt})

    def change_visibility(self, receipt: str, visibility_s: float) -> None:
        """Show a received message again after ``visibility_s`` [s] (0: at once)."""
        with self._lock:
            self._con.execute(self._sql["change_visibility"], {"receipt": receipt, "visible_at": time.time() + visibility_s})

    def counts(self) -> dict[str, int]:
        """``visible``, ``in_flight`` and ``dead`` message counts."""
        with self._lock:
            row = self._con.execute(self._sql["counts"], {"now": time.time()}).fetchone()
        return {"visible": row["visible"], "in_flight": row["in_flight"], "dead": row["dead"]}

    def dead_letters(self) -> list[dict]:
        """Dead-lettered messages: ``message_id``, ``body``, ``receive_count``, ``dead_at``."""
        with self._lock:
            return [dict(r) for r in self._con.execute(self._sql["dead_letters"]).fetchall()]

    def close(self) -> None:
        with self._lock:
            self._con.close()


class SqsQueue:
    """An SQS queue through a boto3 client (:func:`wavebench.pipeline.factories.sqs_client`)."""

    remote = True

    def __init__(self, client, queue_url: str) -> None:
        self.client = client
        self.url = queue_url
        self._arn: str | None = None

    @property
    def arn(self) -> str:
        if self._arn is None:
            attrs = self.client.get_queue_attributes(QueueUrl=self.url, AttributeNames=["QueueArn"])
            self._arn = attrs["Attributes"]["QueueArn"]
        return self._arn

    def send(self, body: str, *, delay_s: float = 0.0) -> str:
        return self.client.send_message(QueueUrl=self.url, MessageBody=body, DelaySeconds=int(delay_s))["MessageId"]

    def receive(self, max_messages: int = 1, *, wait_s: float = 0.0, visibility_s: float = 300.0) -> list[Message]:
        resp = self.client.receive_message(
            QueueUrl=self.url, MaxNumberOfMessages=max(1, min(int(max_messages), 10)),
            WaitTimeSeconds=int(min(wait_s, 20)), VisibilityTimeout=int(visibility_s),
            AttributeNames=["ApproximateReceiveCount"])
        return [Message(m["MessageId"], m["ReceiptHandle"], m["Body"],
                        int(m.get("Attributes", {}).get("ApproximateReceiveCount", 1)))
                for m in resp.get("Messages", [])]

    def delete(self, receipt: str) -> None:
        self.client.delete_message(QueueUrl=self.url, ReceiptHandle=receipt)

    def change_visibility(self, receipt: str, visibility_s: float) -> None:
        self.client.change_message_visibility(QueueUrl=self.url, ReceiptHandle=receipt,
                                              VisibilityTimeout=int(visibility_s))

    def _dlq_url(self) -> str | None:

        attrs = self.client.get_queue_attributes(QueueUrl=self.url, AttributeNames=["RedrivePolicy"])
        policy = attrs.get("Attributes", {}).get("RedrivePolicy")
        if not policy:
            return None
        name = json.loads(policy)["deadLetterTargetArn"].rsplit(":", 1)[-1]
        return self.client.get_queue_url(QueueName=name)["QueueUrl"]

    def counts(self) -> dict[str, int]:
        names = ["ApproximateNumberOfMessages", "ApproximateNumberOfMessagesNotVisible"]
        attrs = self.client.get_queue_attributes(QueueUrl=self.url, AttributeNames=names)["Attributes"]
        dead = 0
        dlq = self._dlq_url()
        if dlq:
            dead = int(self.client.get_queue_attributes(QueueUrl=dlq, AttributeNames=names[:1])["Attributes"][names[0]])
        return {"visible": int(attrs[names[0]]), "in_flight": int(attrs[names[1]]), "dead": dead}

    def dead_letters(self) -> list[dict]:
        """Peek at the dead-letter queue (messages become visible again after a short timeout)."""
        dlq = self._dlq_url()
        if not dlq:
            return []
        resp = self.client.receive_message(QueueUrl=dlq, MaxNumberOfMessages=10, VisibilityTimeout=1,
                                           AttributeNames=["ApproximateReceiveCount"])
        return [{"message_id": m["MessageId"], "body": m["Body"]} for m in resp.get("Messages", [])]

    def close(self) -> None:
        self.client.close()
