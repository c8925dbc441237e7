"""The leaderboard render cache: fingerprints, age refreshes, one render per key at a time, and no reader waiting on another's re-render."""

from __future__ import annotations

import gzip
import threading

import pytest

from wavebench.web.cache import RenderCache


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
    for t in threading.enumerate():
        if t.name == "render-cache-refresh":
            t.join(timeout=10)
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

    assert cache.get("k", 2, never).body == b"old"
    assert cache.peek("k", 2, never).body == b"old"
    assert cache.fresh("k", 2).body == b"old"
    release.set()
    renderer.join(timeout=10)
    assert cache.get("k", 2, never).body == b"new"
    assert cache.fresh("k", 3) is None  # outdated and nobody rendering: the route renders

