"""Rendered leaderboards, kept until the runs behind them change.

Ranking 1,000 runs reads every KPI row from the catalog and runs the leaderboard query: about a
third of a second, which 50 concurrent readers would turn into seconds. The rendered JSON is
kept per (scenario, distribution) together with the catalog's revision
(:meth:`wavebench.pipeline.service.Pipeline.revision`, a few microseconds to read), which changes with
every write to the catalog, so a new, finished, re-processed, deleted or re-baselined run shows
at once. ``max_age_s`` is only a safety net for changes outside the catalog: an entry that is
merely old is served once more while one background thread renders its successor, so readers
never wait on an age refresh. One reader computes a missing or outdated entry; the others do not
wait for it: while it renders they get the body it replaces, when there is one (a burst of
uploads moves the revision every few hundred milliseconds, and each re-render used to hold up
every reader that arrived during it). Only the first read of a key waits for its whole render. The
reader that starts a re-render of a key whose ranking is changing fast (rendered
:data:`BURST_RENDERS` times in :data:`BURST_WINDOW_S`: a burst of uploads) waits for it at most
``wait_s`` (the leaderboard route passes ``render_wait_s``, 0.05 s by default) and is then given
the body it replaces, while the render goes on in a thread of its own and is kept when done:
re-rendering 500 runs takes about 0.1 s, more on a busy machine, and in a burst every ranking
change made one reader wait that long. So during a burst an answer is at most one render behind
the catalog; when the ranking changes now and then, the reader after a change gets it.
A reader that must see its own change (``Cache-Control: no-cache`` on the request, which the
Python client sends) waits for the render in progress instead (``wait_s=None``), as does the
agreement shared by a scenario's leaderboards, which must be that of the revision rendered.

Each body is kept as bytes ready to send, gzip-compressed as well (a 1,000-run leaderboard is
about 0.5 MB of JSON, 60 kB gzipped at the highest level, which costs nothing per request), with an ETag derived from its content, so that a client
revalidating an unchanged leaderboard gets a ``304`` without a body and a re-render that
produces the same bytes keeps the same ETag.
"""

from __future__ import annotations

import gzip
import hashlib
import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field

log = logging.getLogger(__name__)

#: A key is in a burst of changes while it was re-rendered this many times within
#: :data:`BURST_WINDOW_S`: only then does the reader that starts its next render wait at most
#: ``wait_s`` (a burst of uploads re-renders a 500-run leaderboard about twice a second).
BURST_RENDERS = 3
#: [s] see :data:`BURST_RENDERS`.
BURST_WINDOW_S = 10.0

#: Longest a rendered leaderboard is served without being recomputed [s]. The revision sees
#: every catalog change, so this only bounds how long a change made elsewhere can hide.
MAX_AGE_S = 300.0


@dataclass(frozen=True)
class Rendered:
    """A rendered body, its gzip encoding and their entity tags.

    Attributes:
        body: the identity-encoded bytes.
        gzipped: the same, gzip-compressed.
        etag: quoted strong ETag of ``body``; ``gzip_etag`` is that of ``gzipped`` (a different
            representation needs a different strong tag).
    """

    body: bytes
    gzipped: bytes
    etag: str
    gzip_etag: str
    #: Ready-to-send answers built from this body (:func:`wavebench.web.conditional.wire`), by choice of
    #: encoding, 304 and media type; filled on first use, gone with the entry.
    wires: dict = field(default_factory=dict, compare=False, repr=False)

    @classmethod
    def of(cls, body: bytes) -> Rendered:
        """Encode ``body`` once: gzip it and tag both from a digest of its content."""
        digest = hashlib.blake2b(body, digest_size=12).hexdigest()
        return cls(body, gzip.compress(body, compresslevel=9), f'"{digest}"', f'"{digest}-gz"')


@dataclass
class _Entry:
    fingerprint: Hashable
    made_at: float
    rendered: Rendered


class RenderCache:
    """Thread-safe cache of rendered bodies keyed by name and validated by a fingerprint.

    Args:
        max_age_s: [s] entries older than this are recomputed even with the same fingerprint.
    """

    def __init__(self, max_age_s: float = MAX_AGE_S) -> None:
        if not max_age_s >= 0:
            raise ValueError(f"max_age_s must be >= 0 s, got {max_age_s}")
        self.max_age_s = max_age_s
        self._entries: dict[Hashable, _Entry] = {}
        self._locks: dict[Hashable, threading.Lock] = {}
        self._guard = threading.Lock()
        self._renders: dict[Hashable, deque] = {}  # completion times of each key's last renders

    def _lock(self, key: Hashable) -> threading.Lock:
        with self._guard:
            return self._locks.setdefault(key, threading.Lock())

    def _render(self, key: Hashable, fingerprint: Hashable, render: Callable[[], bytes]) -> Rendered:
        rendered = Rendered.of(render())
        now = time.monotonic()
        self._entries[key] = _Entry(fingerprint, now, rendered)
        self._renders.setdefault(key, deque(maxlen=BURST_RENDERS)).append(now)
        return rendered

    def _refresh(self, key: Hashable, fingerprint: Hashable, render: Callable[[], bytes]) -> None:
        lock = self._lock(key)
        if not lock.acquire(blocking=False):
            return  # someone is rendering it already
        try:
            self._render(key, fingerprint, render)
        except Exception:  # the next reader renders in its own thread and sees the error
            log.exception("refreshing %r failed", key)
            self._entries.pop(key, None)
        finally:
            lock.release()

    def fresh(self, key: Hashable, fingerprint: Hashable, current_only: bool = False) -> Rendered | None:
        """The cached body for ``key`` when its fingerprint matches and it is younger than
        ``max_age_s`` (or, unless ``current_only``, the body a render in progress replaces), else
        None; never blocks, never renders, never starts a refresh.

        What :mod:`wavebench.web.fastpath` answers from: anything else (a miss, an old entry, an error)
        is left to the route, which owns rendering and refreshing.
        """
        entry = self._entries.get(key)
        if entry is None or time.monotonic() - entry.made_at > self.max_age_s:
            return None
        if entry.fingerprint != fingerprint and (current_only or not self._rendering(key)):
            return None
        return entry.rendered

    def in_burst(self, key: Hashable) -> bool:
        """Whether ``key`` was rendered :data:`BURST_RENDERS` times within the last
        :data:`BURST_WINDOW_S` seconds: its ranking is changing fast."""
        done = self._renders.get(key)
        return done is not None and len(done) == BURST_RENDERS and time.monotonic() - done[0] <= BURST_WINDOW_S

    def _rendering(self, key: Hashable) -> bool:
        """Whether a reader is rendering ``key`` now (so others are given the entry it replaces)."""
        lock = self._locks.get(key)
        return lock is not None and lock.locked()

    def peek(self, key: Hashable, fingerprint: Hashable, render: Callable[[], bytes],
             current_only: bool = False) -> Rendered | None:
        """The cached body for ``key`` when its fingerprint matches, or (unless ``current_only``)
        when another reader is rendering its successor; else None. Never blocks.

        An entry older than ``max_age_s`` is still returned while a background thread renders
        its successor with ``render``. Lets an event loop answer hits itself and hand only
        misses to a thread (:meth:`get`).
        """
        entry = self._entries.get(key)
        if entry is None:
            return None
        if entry.fingerprint != fingerprint:  # outdated: usable only while its successor renders
            return entry.rendered if self._rendering(key) and not current_only else None
        if time.monotonic() - entry.made_at > self.max_age_s and not self._lock(key).locked():
            threading.Thread(target=self._refresh, args=(key, fingerprint, render), daemon=True,
                             name="render-cache-refresh").start()
        return entry.rendered

    def get(self, key: Hashable, fingerprint: Hashable, render: Callable[[], bytes],
            wait_s: float | None = None) -> Rendered:
        """The rendered body for ``key``.

        Cached when the fingerprint matches; when it matches but the entry is older than
        ``max_age_s``, the old body is returned and a background thread renders a new one.
        Otherwise rendered now (or, by ``wait_s``, a little later); errors from ``render``
        propagate and nothing is cached.

        Args:
            wait_s: [s] None: the body of ``fingerprint`` itself, waiting for a render in progress
                or rendering it (what a reader that must see its own change asks for). A number:
                while another reader renders, the body that render replaces at once; and when this
                reader starts the render of a key in a burst of changes (:meth:`in_burst`), the
                render runs in a thread of its own and this reader waits at most ``wait_s`` for
                it, then gets the body it replaces (an error of a render that ends within the wait
                propagates; a later one is logged and the entry dropped, so the next reader renders
                again). Outside a burst the reader that starts a render waits for it.
        """
        current_only = wait_s is None
        cached = self.peek(key, fingerprint, render, current_only)
        if cached is not None:
            return cached
        lock = self._lock(key)
        if not lock.acquire(blocking=False):
            entry = self._entries.get(key)
            if entry is not None and not current_only:  # rendered by another reader now: not worth waiting for
                return entry.rendered
            lock.acquire()
        entry = self._entries.get(key)  # another reader may have rendered it meanwhile
        if not current_only and entry is not None and entry.fingerprint != fingerprint and self.in_burst(key):
            return self._render_within(key, fingerprint, render, lock, wait_s, entry.rendered)
        try:
            if entry is not None and entry.fingerprint == fingerprint:
                return entry.rendered
            return self._render(key, fingerprint, render)
        finally:
            lock.release()

    def _render_within(self, key: Hashable, fingerprint: Hashable, render: Callable[[], bytes],
                       lock: threading.Lock, wait_s: float, previous: Rendered) -> Rendered:
        """Render in a thread that releases ``lock`` (held by the caller) when done; the render if
        it is done within ``wait_s``, else ``previous``."""
        finished, outcome = threading.Event(), {}

        def work() -> None:
            try:
                outcome["rendered"] = self._render(key, fingerprint, render)
            except BaseException as exc:  # the reader re-raises it if it still waits; logged either way
                outcome["error"] = exc
                log.exception("re-rendering %r failed", key)
                self._entries.pop(key, None)  # the next reader renders again
            finally:
                lock.release()
                finished.set()

        try:
            threading.Thread(target=work, daemon=True, name="render-cache-render").start()
        except BaseException:
            lock.release()
            raise
        if not finished.wait(max(0.0, wait_s)):
            return previous
        if "error" in outcome:
            raise outcome["error"]
        return outcome["rendered"]

    def clear(self) -> None:
        """Forget every entry (after a change this process made and wants visible at once)."""
        with self._guard:
            self._entries.clear()
