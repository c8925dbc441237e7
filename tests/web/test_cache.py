"""The leaderboard render cache: fingerprints, age refreshes, one render per key at a time, and no reader waiting on another's re-render."""

from __future__ import annotations

import gzip
import threading

import pytest

from wavebench.web.cache import BURST_RENDERS, RenderCache


def _join(name: str) -> None:
    """Wait (boundedly) for the cache's background threads called ``name``."""
    for t in threading.enumerate():
        if t.name == name:
            t.join(timeout=10)


def test_same_fingerprint_is_served_from_cache_and_a_new_one_renders():
    cache, calls = RenderCache(max_age_s=60), []

    def render():
        calls.append(1)
        return f"body{len(calls)}".encode()

    assert cache.get("k", 1, render).body == b"body1"
    assert cache.get("k", 1, render).body == b"body1"
    assert gzip.decompress(cache.get("k", 1, render).gzipped) == b"body1"
    assert cache.get("k", 2, render).body == b"body2"
    assert cache.get("other", 2, render).body == b"body3"
    cache.clear()
    assert cache.get("k", 2, render).body == b"body4"


def test_an_old_entry_is_served_once_more_while_it_is_refreshed():
    cache, n = RenderCache(max_age_s=0), iter(range(100))
    first = cache.get("k", 1, lambda: b"v%d" % next(n))
    assert first.body == b"v0"
    assert cache.get("k", 1, lambda: b"v%d" % next(n)).body == b"v0"  # stale, refresh started
    _join("render-cache-refresh")
    assert cache.get("k", 1, lambda: b"never").body != b"v0"


def test_concurrent_first_readers_wait_for_one_render():
    cache, calls, release = RenderCache(max_age_s=60), [], threading.Event()

    def render():
        calls.append(1)
        assert release.wait(timeout=10)
        return b"x"

    results = []
    threads = [threading.Thread(target=lambda: results.append(cache.get("k", 1, render).body)) for _ in range(8)]
    for t in threads:
        t.start()
    release.set()
    for t in threads:
        t.join(timeout=10)
    assert results == [b"x"] * 8 and len(calls) == 1


def test_render_errors_propagate_and_are_not_cached():
    cache = RenderCache()

    def broken():
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        cache.get("k", 1, broken)
    assert cache.get("k", 1, lambda: b"ok").body == b"ok"
    with pytest.raises(ValueError, match="max_age_s"):
        RenderCache(max_age_s=-1)


def test_peek_answers_hits_only_and_never_renders_a_miss():
    cache, calls = RenderCache(max_age_s=60), []

    def render():
        calls.append(1)
        return b"body"

    assert cache.peek("k", 1, render) is None and calls == []
    cache.get("k", 1, render)
    assert cache.peek("k", 1, render).body == b"body"
    assert cache.peek("k", 2, render) is None and len(calls) == 1


def test_while_one_reader_renders_a_new_revision_the_others_get_the_body_it_replaces():
    cache = RenderCache(max_age_s=60)
    cache.get("k", 1, lambda: b"old")
    started, release = threading.Event(), threading.Event()

    def slow():
        started.set()
        assert release.wait(timeout=10)
        return b"new"

    renderer = threading.Thread(target=lambda: cache.get("k", 2, slow))
    renderer.start()
    assert started.wait(timeout=10)
    # The render of revision 2 is held: other readers of revision 2 are answered at once, with
    # revision 1's body, by every way in (none of them renders: their render would fail).
    def never() -> bytes:
        raise AssertionError("a second render")

    assert cache.get("k", 2, never, wait_s=0.05).body == b"old"
    assert cache.peek("k", 2, never).body == b"old"
    assert cache.fresh("k", 2).body == b"old"
    # A reader that must see revision 2 itself waits for that render and gets its body.
    assert cache.fresh("k", 2, current_only=True) is None and cache.peek("k", 2, never, current_only=True) is None
    current = []
    waiter = threading.Thread(target=lambda: current.append(cache.get("k", 2, never).body))
    waiter.start()
    waiter.join(timeout=0.2)
    assert waiter.is_alive() and current == []  # still held by the render
    release.set()
    renderer.join(timeout=10)
    waiter.join(timeout=10)
    assert current == [b"new"]
    assert cache.get("k", 2, never).body == b"new"
    assert cache.fresh("k", 3) is None  # outdated and nobody rendering: the route renders



def _burst(cache: RenderCache, key: str, last: bytes) -> None:
    """Render ``key`` BURST_RENDERS times at once, the last body ``last`` under fingerprint 1."""
    for k in range(BURST_RENDERS - 1):
        cache.get(key, -1 - k, lambda: b"earlier")
    cache.get(key, 1, lambda: last)
    assert cache.in_burst(key)


def test_outside_a_burst_the_reader_that_starts_a_re_render_waits_for_it():
    # Why: a researcher whose run just finished read the leaderboard without it (the body the
    # render replaced), when nothing else was changing it.
    cache = RenderCache(max_age_s=60)
    cache.get("k", 1, lambda: b"old")
    assert not cache.in_burst("k")
    assert cache.get("k", 2, lambda: b"new", wait_s=0).body == b"new"


def test_the_reader_that_starts_a_re_render_waits_at_most_wait_s_and_the_render_is_kept():
    cache = RenderCache(max_age_s=60)
    _burst(cache, "k", b"old")
    release, started = threading.Event(), threading.Event()

    def slow():
        started.set()
        assert release.wait(timeout=10)
        return b"new"

    # The reader that starts revision 2's render is answered with revision 1's body once its
    # wait is over, while the render goes on in its own thread.
    assert cache.get("k", 2, slow, wait_s=0.01).body == b"old"
    assert started.wait(timeout=10)
    assert cache.fresh("k", 2).body == b"old"  # still rendering: the body it replaces

    def never() -> bytes:
        raise AssertionError("a second render")

    assert cache.get("k", 2, never, wait_s=0.01).body == b"old"
    release.set()
    _join("render-cache-render")
    assert cache.get("k", 2, never, wait_s=0.01).body == b"new"
    # A render done within the wait is what the reader gets; a first read always waits.
    assert cache.get("k", 3, lambda: b"quick", wait_s=10).body == b"quick"
    assert cache.get("first", 1, lambda: b"only", wait_s=0).body == b"only"


def test_a_re_render_that_fails_within_the_wait_raises_and_one_that_fails_later_is_dropped():
    cache = RenderCache(max_age_s=60)
    _burst(cache, "k", b"old")

    def broken():
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        cache.get("k", 2, broken, wait_s=10)
    cache.get("k", 2, lambda: b"fixed")
    release = threading.Event()

    def late():
        assert release.wait(timeout=10)
        raise RuntimeError("late")

    assert cache.get("k", 3, late, wait_s=0.01).body == b"fixed"
    release.set()
    _join("render-cache-render")
    # The failed render left no entry: the next reader renders (and waits, there being no body).
    assert cache.fresh("k", 3) is None
    assert cache.get("k", 3, lambda: b"again", wait_s=0).body == b"again"
