"""The consumer: receive queue messages, hand them to the handler as SQS events, delete on success.

Received messages are leased for ``lease_s`` and the lease is extended every third of it while
the batch is handled (a heartbeat thread), so a consumer killed mid-batch holds none of them for
longer than ``lease_s``: another consumer takes them up then.

Runs as a thread inside the web app (embedded default), as ``wavebench worker`` in its own
process, or not at all on AWS (Lambda's SQS event source does this job there). A message the
handler fails on is left on the queue and shown again after ``retry_delay_s``; the queue
dead-letters it after ``max_receives`` receives.
"""

from __future__ import annotations

import logging
import threading
import time

from wavebench.pipeline import events
from wavebench.pipeline.handlers import handler

log = logging.getLogger(__name__)

#: Messages taken per receive (SQS's maximum batch).
BATCH = 10

#: Queue/store errors in a row after which a receive loop gives up.
MAX_CONSECUTIVE_ERRORS = 5


class Worker:
    """Consumes a queue with :func:`wavebench.pipeline.handlers.handler`.

    Args:
        queue: a :class:`wavebench.pipeline.queue.LocalQueue` or :class:`wavebench.pipeline.queue.SqsQueue`.
        deps: handler dependencies.
        settings: pipeline settings (visibility, waits, retry delay).
    """

    def __init__(self, queue, deps, settings) -> None:
        self.queue = queue
        self.deps = deps
        self.settings = settings
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def poll_once(self, *, wait_s: float | None = None, max_messages: int = BATCH) -> int:
        """One receive and its handling; returns the number of messages received."""
        wait = self.settings.wait_time_s if wait_s is None else wait_s
        # A short visibility timeout (tests, impatient deployments) shortens the lease too.
        lease_s = min(self.settings.lease_s, self.settings.visibility_timeout_s)
        messages = self.queue.receive(max_messages, wait_s=wait, visibility_s=lease_s)
        if not messages:
            return 0
        event = events.sqs_event([(m.message_id, m.receipt, m.body, m.receive_count) for m in messages],
                                 queue_arn=self.queue.arn, region=self.settings.region)
        started = time.monotonic()
        with _Lease(self.queue, [m.receipt for m in messages], lease_s):
            response = handler(event, None, self.deps)
        failed = {f["itemIdentifier"] for f in response.get("batchItemFailures", [])}
        for m in messages:
            if m.message_id in failed:
                self.queue.change_visibility(m.receipt, self.settings.retry_delay_s)
            else:
                self.queue.delete(m.receipt)
        log.info("handled %d message(s) in %.2f s, %d to retry", len(messages), time.monotonic() - started, len(failed))
        return len(messages)

    def run(self, *, once: bool = False, max_messages: int | None = None, timeout_s: float | None = None,
            threads: int | None = None) -> int:
        """Consume until stopped, or (``once``) until the queue is empty.

        Args:
            once: stop when a receive finds nothing.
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

    def _loop_until(self, once: bool, counter: _Counter, deadline: float | None) -> None:
        errors = 0
        while not self._stop.is_set() and counter.error is None:
            if deadline is not None and time.monotonic() >= deadline:
                return
            left = counter.left()
            if left <= 0:
                return
            wait = self.settings.wait_time_s
            if deadline is not None:
                wait = max(0.0, min(wait, deadline - time.monotonic()))
            try:
                n = self.poll_once(wait_s=wait, max_messages=left)
            except Exception as exc:
                # A queue or store call failed (the handler's own failures are per message).
                # Ride out a blip; give up when the endpoint stays down.
                errors += 1
                log.warning("receive loop error %d/%d: %s", errors, MAX_CONSECUTIVE_ERRORS, exc)
                if errors >= MAX_CONSECUTIVE_ERRORS:
                    counter.error = exc
                    if threading.current_thread() is threading.main_thread():
                        raise
                    return
                self._stop.wait(self.settings.poll_interval_s * errors)
                continue
            errors = 0
            counter.add(n)
            if n == 0 and once:
                return

    def drain(self, timeout_s: float) -> int:
        """Handle messages until none is visible, at most ``timeout_s`` [s]; returns the count."""
        return self.run(once=True, timeout_s=timeout_s)

    def start(self) -> None:
        """Consume in a daemon thread until :meth:`stop`."""
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="wavebench-worker", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        errors = 0
        while not self._stop.is_set():
            try:
                # Short waits keep stop() responsive; the local queue wakes at once on a send.
                self.poll_once(wait_s=min(1.0, self.settings.wait_time_s))
                errors = 0
            except Exception as exc:
                # The embedded consumer outlives endpoint outages: back off, up to a minute.
                errors += 1
                if errors == 1:
                    log.exception("consumer iteration failed")
                else:
                    log.warning("consumer iteration failed again (%d in a row): %s", errors, exc)
                self._stop.wait(min(60.0, self.settings.poll_interval_s * 2 ** min(errors, 10)))

    def stop(self, timeout_s: float = 30.0) -> None:
        """Ask the thread to stop and wait at most ``timeout_s`` [s] for it."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None


class _Lease:
    """Keeps received messages hidden while they are handled: extends their visibility to
    ``lease_s`` every third of it, from a thread, until the ``with`` block ends."""

    def __init__(self, queue, receipts: list[str], lease_s: float) -> None:
        self.queue, self.receipts, self.lease_s = queue, receipts, lease_s
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._beat, name="wavebench-lease", daemon=True)

    def __enter__(self) -> _Lease:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._done.set()
        self._thread.join()

    def _beat(self) -> None:
        while not self._done.wait(self.lease_s / 3):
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

    def left(self) -> int:
        with self._lock:
            return BATCH if self.limit is None else min(BATCH, self.limit - self.value)

    def add(self, n: int) -> None:
        with self._lock:
            self.value += n
