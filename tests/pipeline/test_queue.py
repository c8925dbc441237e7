"""The durable local queue keeps SQS's semantics; the SQS wrapper works against moto."""

from __future__ import annotations

import threading
from pathlib import Path

from wavebench.pipeline.queue import LocalQueue, SqsQueue


def test_visibility_timeout_hides_then_redelivers(tmp_path: Path) -> None:
    q = LocalQueue(tmp_path / "q.sqlite", max_receives=5)
    q.send("hello")
    first = q.receive(10, visibility_s=0.3)
    assert [m.body for m in first] == ["hello"] and first[0].receive_count == 1
    assert q.receive(10) == []
    assert q.counts() == {"visible": 0, "in_flight": 1, "dead": 0}
    again = q.receive(10, wait_s=5, visibility_s=30)  # waits until the 0.3 s lease runs out
    assert again[0].message_id == first[0].message_id and again[0].receive_count == 2
    q.delete(first[0].receipt)  # a stale receipt deletes nothing
    assert q.counts()["in_flight"] == 1
    q.delete(again[0].receipt)
    assert q.counts() == {"visible": 0, "in_flight": 0, "dead": 0}


def test_dead_letter_after_max_receives(tmp_path: Path) -> None:
    q = LocalQueue(tmp_path / "q.sqlite", max_receives=2)
    mid = q.send("poison")
    for expected in (1, 2):
        (m,) = q.receive(1, visibility_s=30)
        assert m.receive_count == expected
        q.change_visibility(m.receipt, 0)
    assert q.receive(1) == []
    dead = q.dead_letters()
    assert [(d["message_id"], d["body"], d["receive_count"]) for d in dead] == [(mid, "poison", 2)]
    assert q.counts() == {"visible": 0, "in_flight": 0, "dead": 1}


def test_messages_survive_reopen(tmp_path: Path) -> None:
    q = LocalQueue(tmp_path / "q.sqlite")
    q.send("a")
    q.send("b")
    (m,) = q.receive(1, visibility_s=0)
    q.close()
    q2 = LocalQueue(tmp_path / "q.sqlite")
    assert sorted(m.body for m in q2.receive(10)) == ["a", "b"]
    q2.close()


def test_long_poll_wakes_on_send_from_another_thread(tmp_path: Path) -> None:
    q = LocalQueue(tmp_path / "q.sqlite", poll_interval_s=30.0)
    started = threading.Event()
    got: list = []

    def consume() -> None:
        started.set()
        got.extend(q.receive(1, wait_s=20))

    t = threading.Thread(target=consume)
    t.start()
    started.wait(5)
    q.send("ping")
    t.join(10)
    assert not t.is_alive()
    assert [m.body for m in got] == ["ping"]


def test_concurrent_receivers_never_share_a_message(tmp_path: Path) -> None:
    q = LocalQueue(tmp_path / "q.sqlite")
    for k in range(40):
        q.send(str(k))
    seen: list[str] = []
    lock = threading.Lock()

    def consume() -> None:
        other = LocalQueue(tmp_path / "q.sqlite")
        while batch := other.receive(3, visibility_s=60):
            with lock:
                seen.extend(m.body for m in batch)
        other.close()

    threads = [threading.Thread(target=consume) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert sorted(seen, key=int) == [str(k) for k in range(40)]


def test_sqs_queue_over_moto(s3_settings) -> None:
    from wavebench.pipeline.factories import sqs_client

    q = SqsQueue(sqs_client(s3_settings), s3_settings.queue_url)
    # The bucket notification's s3:TestEvent is the first message; drain it.
    for m in q.receive(10, wait_s=1, visibility_s=30):
        q.delete(m.receipt)
    q.send('{"x": 1}')
    (m,) = q.receive(10, wait_s=2, visibility_s=30)
    assert m.body == '{"x": 1}' and m.receive_count == 1
    q.delete(m.receipt)
    assert q.counts() == {"visible": 0, "in_flight": 0, "dead": 0}
    assert q.arn.endswith(":" + s3_settings.bucket)
