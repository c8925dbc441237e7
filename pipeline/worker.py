"""The consumer: receive queue messages, hand each to the handler as an SQS event, delete on success.

Received messages are leased for ``lease_s`` and the lease is extended every third of it while
the batch is handled (a heartbeat thread), so a consumer killed mid-batch holds none of them for
longer than ``lease_s``: another consumer takes them up then. Each message is deleted as soon as
it is handled, so a consumer killed half-way through a batch gives back only what it had not
finished.

Runs as ``serve``'s consumer process (``wavebench worker --server-consumer``), as a thread of an
app made with ``run_consumer`` (an app served in-process), as ``wavebench worker`` in its own
process, or not at all on AWS (Lambda's SQS event source does this job there). A message the
handler fails on is left on the queue and shown again after a backoff that doubles with every
receive (``retry_delay_s``, ``2 × retry_delay_s``, ... up to the setting ``max_backoff_s``); the queue
dead-letters it after ``max_receives`` receives.

Faults of the store or the queue are not the run's: after a failed message the consumer checks
that the store answers, and while it does not (or while receiving fails) it receives nothing,
so an outage does not use up the runs' receives. It waits with the same bounded doubling backoff
and carries on by itself when the endpoint is back; only a ``once`` consumer (a drain) gives up,
after :data:`MAX_CONSECUTIVE_ERRORS` failed attempts in a row.

Every handled message leaves one log line (logger ``wavebench.pipeline.worker``, level INFO):
``run <id> <outcome> in <s> s (<kind>, receive <n>)`` (a processed upload's line ends with the seconds
of each stage, as its status object's ``stages_s`` has them), the outcome being ``done``, ``rejected``,
``failed`` (the run failed on its last receive, or cannot be recomputed), ``retry`` (it failed
and its message comes back), ``current`` (settled before: a redelivered message, nothing done
again), ``waiting`` (its other raw object's event will process it), ``skipped`` (someone else
holds it) or ``deleted``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from datetime import datetime

from wavebench.pipeline import events, jobs, keys
from wavebench.pipeline.handlers import handler

log = logging.getLogger(__name__)

#: Most messages one receive may take (SQS's maximum batch); ``settings.receive_batch`` says how
#: many a loop takes. The default, 1, keeps every run off the lease of another: a loop holding a
#: batch handles it in order, so each run would wait behind the slow ones before it while other
#: loops and processes sat idle.
BATCH = 10

#: Failed attempts in a row (receives, or store checks) after which a ``once`` consumer gives up.
MAX_CONSECUTIVE_ERRORS = 5

#: A key no run uses, written and deleted to tell whether the store answers (a status key: the
#: prefix the handler's own writes must reach; the catalog's listing skips it).
PROBE_KEY = "status/.reachable"
#: What the check writes: a page, so that a disk without room for one fails it.
PROBE = b"\0" * 4096


def backoff_s(attempt: int, base_s: float, cap_s: float) -> float:
    """[s] the wait before attempt ``attempt + 1``: ``base_s`` doubled per attempt, at most ``cap_s``."""
    return min(cap_s, base_s * 2 ** max(0, min(attempt - 1, 30)))


class Worker:
    """Consumes a queue with :func:`wavebench.pipeline.handlers.handler`.

    Args:
        queue: a :class:`wavebench.pipeline.queue.LocalQueue` or :class:`wavebench.pipeline.queue.SqsQueue`.
        deps: handler dependencies.
        settings: pipeline settings (visibility, waits, retry delay).
        housekeeping: called before every receive of a consuming loop (its errors are logged):
            the embedded consumer recovers unfinished uploads there.
    """

    def __init__(self, queue, deps, settings, *, housekeeping: Callable[[], object] | None = None) -> None:
        self.queue = queue
        self.housekeeping = housekeeping
        self.deps = deps
        self.settings = settings
        self.max_backoff_s = float(settings.max_backoff_s)
        self.batch = settings.receive_batch  # 1 to BATCH (the setting's bounds)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._outage = threading.Event()  # the store did not answer after a failed message

    def poll_once(self, *, wait_s: float | None = None, max_messages: int | None = None) -> int:
        """One receive and its handling; returns the number of messages received.

        Raises:
            Exception: the receive failed, or (after a failed message) the store does not answer;
                the messages not handled yet are offered again after a backoff.
        """
        wait = self.settings.wait_time_s if wait_s is None else wait_s
        max_messages = self.batch if max_messages is None else max_messages
        # A short visibility timeout (tests, impatient deployments) shortens the lease too.
        lease_s = min(self.settings.lease_s, self.settings.visibility_timeout_s)
        messages = self.queue.receive(max_messages, wait_s=wait, visibility_s=lease_s)
        if not messages:
            return 0
        with _Lease(self.queue, [m.receipt for m in messages], lease_s) as lease:
            for k, m in enumerate(messages):
                ok = self._handle(m, lease)
                if not ok and not self.store_answers():
                    # An outage, not the runs' fault: give the rest back untouched (they come
                    # back after the backoff; their receive counts went up once, at receive).
                    delay = backoff_s(1, max(1.0, self.settings.retry_delay_s), self.max_backoff_s)
                    for rest in messages[k + 1:]:
                        lease.settle(rest.receipt, self._quietly, self.queue.change_visibility, rest.receipt, delay)
                    raise StoreUnreachable(f"the store does not answer; {len(messages) - k - 1} message(s) "
                                           f"given back for {delay:.0f} s")
        return len(messages)

    def _handle(self, m, lease: _Lease) -> bool:
        """Handle one message, settle it on the queue and log its outcome; whether it succeeded."""
        started, since = time.monotonic(), time.time()
        event = events.sqs_event([(m.message_id, m.receipt, m.body, m.receive_count)],
                                 queue_arn=self.queue.arn, region=self.settings.region)
        response = handler(event, None, self.deps)
        ok = not response.get("batchItemFailures")
        if ok:
            # A delete that fails (the queue is down) only means the message comes back: the
            # handler leaves a handled run alone.
            lease.settle(m.receipt, self._quietly, self.queue.delete, m.receipt)
        else:
            delay = backoff_s(m.receive_count, self.settings.retry_delay_s, self.max_backoff_s)
            lease.settle(m.receipt, self._quietly, self.queue.change_visibility, m.receipt, delay)
        kind, run_id = describe(m.body)
        if run_id is not None:
            outcome, doc = self._outcome(run_id, kind, ok, m.receive_count, since)
            stages = (doc or {}).get("stages_s") if outcome == "done" and kind == "upload" else None
            log.info("run %s %s in %.2f s (%s, receive %d%s)", run_id, outcome, time.monotonic() - started, kind,
                     m.receive_count, "".join(f"; {k} {v:.2f} s" for k, v in (stages or {}).items()))
        else:
            log.debug("message %s (%s) handled in %.2f s", m.message_id, kind, time.monotonic() - started)
        return ok

    def _outcome(self, run_id: str, kind: str, ok: bool, receive_count: int, since: float) -> tuple[str, dict | None]:
        """The outcome word of the run's log line, and its status document when read."""
        if not ok:
            return ("failed" if receive_count >= self.settings.max_receives else "retry"), None
        if kind == jobs.REPRODUCE:
            return "done", None  # the re-simulation's own outcome is in the run's status
        try:
            doc = self.deps.states.current(run_id)
        except Exception:  # the line is bookkeeping; the message was handled
            return "handled", None
        status = (doc or {}).get("status")
        if status in ("done", "rejected", "failed"):
            # Settled before this message was taken up: a redelivery, nothing was done again.
            return ("current" if _written_before(doc, since) else status), doc
        if status is None:
            return ("deleted" if self._deleted(run_id) else "waiting"), doc
        return ("waiting" if status == "queued" else "skipped"), doc

    def _deleted(self, run_id: str) -> bool:
        try:
            return self.deps.states.deleted(run_id)
        except Exception:
            return False

    def store_answers(self) -> bool:
        """Whether the store takes a small write now (the outage check: an unreachable endpoint
        and a full disk both fail it)."""
        try:
            self.deps.store.put_bytes(PROBE_KEY, PROBE)
            self.deps.store.delete(PROBE_KEY)
        except Exception as exc:
            log.warning("the store does not answer: %s: %s", type(exc).__name__, exc)
            self._outage.set()
            return False
        self._outage.clear()
        return True

    @staticmethod
    def _quietly(call, *args) -> None:
        try:
            call(*args)
        except Exception as exc:
            log.warning("queue call %s failed: %s: %s", getattr(call, "__name__", call), type(exc).__name__, exc)

    def run(self, *, once: bool = False, max_messages: int | None = None, timeout_s: float | None = None,
            threads: int | None = None) -> int:
        """Consume until stopped, or (``once``) until the queue is empty.

        Args:
            once: stop when a receive finds nothing (and give up when the queue or store stays
                unreachable for :data:`MAX_CONSECUTIVE_ERRORS` attempts).
            max_messages: stop after about this many messages (a batch in flight is finished).
            timeout_s: [s] stop after this long.
            threads: receive loops run side by side (default ``settings.worker_threads``); runs
                spend much of their time waiting on the store, so a few loops raise throughput.

        Returns:
            Number of messages handled.
        """
        n = threads or self.settings.worker_threads
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        counter = _Counter(max_messages)
        if n == 1:
            self._loop_until(once, counter, deadline)
            return counter.value
        loops = [threading.Thread(target=self._loop_until, args=(once, counter, deadline), daemon=True)
                 for _ in range(n)]
        for t in loops:
            t.start()
        for t in loops:
            t.join()
        if counter.error is not None:
            raise counter.error
        return counter.value

    def _loop_until(self, once: bool, counter: _Counter, deadline: float | None, *, max_wait_s: float | None = None) -> None:
        errors = 0
        while not self._stop.is_set() and counter.error is None:
            if deadline is not None and time.monotonic() >= deadline:
                return
            left = counter.left(self.batch)
            if left <= 0:
                return
            wait = self.settings.wait_time_s if max_wait_s is None else min(max_wait_s, self.settings.wait_time_s)
            if deadline is not None:
                wait = max(0.0, min(wait, deadline - time.monotonic()))
            if self.housekeeping is not None and not self._outage.is_set():
                try:
                    self.housekeeping()
                except Exception as exc:
                    log.warning("consumer housekeeping failed: %s: %s", type(exc).__name__, exc)
            try:
                if self._outage.is_set() and not self.store_answers():
                    raise StoreUnreachable("the store still does not answer")
                n = self.poll_once(wait_s=wait, max_messages=left)
            except Exception as exc:
                # The queue or the store is unreachable (the handler's own failures are per
                # message). Back off, doubling, and try again: the endpoint may come back.
                errors += 1
                pause = backoff_s(errors, self.settings.poll_interval_s, self.max_backoff_s)
                log.warning("consumer: %s: %s (%d in a row; next attempt in %.1f s)", type(exc).__name__, exc,
                            errors, pause)
                if once and errors >= MAX_CONSECUTIVE_ERRORS:
                    counter.error = exc
                    if threading.current_thread() is threading.main_thread():
                        raise
                    return
                if deadline is not None:
                    pause = max(0.0, min(pause, deadline - time.monotonic()))
                self._stop.wait(pause)
                continue
            if errors:
                log.info("consumer: the queue and store answer again after %d failed attempt(s)", errors)
            errors = 0
            counter.add(n)
            if n == 0 and once:
                return

    def drain(self, timeout_s: float) -> int:
        """Handle messages until none is visible, at most ``timeout_s`` [s]; returns the count."""
        return self.run(once=True, timeout_s=timeout_s)

    def start(self) -> None:
        """Consume in a daemon thread until :meth:`stop`; it outlives outages of the queue and store."""
        self._stop.clear()
        # Short waits keep stop() responsive; the local queue wakes at once on a send.
        self._thread = threading.Thread(target=self._loop_until, args=(False, _Counter(None), None),
                                        kwargs={"max_wait_s": 1.0}, name="wavebench-worker", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 30.0) -> None:
        """Ask the thread to stop and wait at most ``timeout_s`` [s] for it."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None


def _written_before(doc: dict, since: float) -> bool:
    try:
        return datetime.fromisoformat(doc["updated_at"]).timestamp() < since
    except (KeyError, TypeError, ValueError):
        return False


class StoreUnreachable(ConnectionError):
    """The object store does not answer (raised by the consumer's outage check)."""


def describe(body: str) -> tuple[str, str | None]:
    """``(kind, run_id)`` of a message: ``upload`` (an ObjectCreated event), ``reprocess`` or
    ``reproduce`` (the pipeline's own jobs), ``test`` or ``other``; the run id when it names one."""
    try:
        parsed = events.parse_body(body)
        job = jobs.parse(parsed)
    except Exception:
        return "other", None
    if job is not None:
        return job.kind, job.run_id
    if events.is_test_event(parsed):
        return "test", None
    for ref in events.iter_objects(parsed):
        raw = keys.parse_raw_key(ref.key)
        if raw is not None:
            return "upload", raw[1]
    return "other", None


class _Lease:
    """Keeps received messages hidden while they are handled: extends their visibility to
    ``lease_s`` every third of it, from a thread, until the ``with`` block ends or the message
    is settled (deleted, or given back)."""

    def __init__(self, queue, receipts: list[str], lease_s: float) -> None:
        self.queue, self.lease_s = queue, lease_s
        self.receipts = list(receipts)
        self._lock = threading.Lock()
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._beat, name="wavebench-lease", daemon=True)

    def __enter__(self) -> _Lease:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._done.set()
        self._thread.join()

    def settle(self, receipt: str, call, *args) -> None:
        """Stop extending one message's lease and ``call(*args)`` (its delete, or its new
        visibility), so no heartbeat lands after it."""
        with self._lock:
            if receipt in self.receipts:
                self.receipts.remove(receipt)
            call(*args)

    def _beat(self) -> None:
        while not self._done.wait(self.lease_s / 3):
            with self._lock:
                for receipt in self.receipts:
                    try:
                        self.queue.change_visibility(receipt, self.lease_s)
                    except Exception as exc:  # a blip: the next beat tries again, within the lease
                        log.warning("could not extend a message lease: %s", exc)


class _Counter:
    """Messages handled across receive loops, against an optional limit."""

    def __init__(self, limit: int | None) -> None:
        self.limit = limit
        self.value = 0
        self.error: Exception | None = None
        self._lock = threading.Lock()

    def left(self, batch: int) -> int:
        with self._lock:
            return batch if self.limit is None else min(batch, self.limit - self.value)

    def add(self, n: int) -> None:
        with self._lock:
            self.value += n
