"""Cache hits of public reads answered in a plain ASGI layer in front of FastAPI and its middleware.

The leaderboard JSON and page are read far more often than anything else, and a hit of their
render cache (:mod:`wavebench.web.cache`) is a few bytes already encoded. Through FastAPI such a hit still
pays for routing, the request object, parameter validation, dependency resolution, a response
object and the middleware stack: about 0.3 ms of Python per request, which is what 50
concurrent clients queue behind. This layer recognises those paths by prefix, reads the same
cache with the same fingerprint the route uses, and sends bytes built once per cached body by
the route's own code (:func:`wavebench.web.conditional.wire`), so both answer identically, header for
header; about 12 µs of Python per hit, most of it reading the catalog's revision.

It only ever answers a *fresh* hit (or, while a render of the current revision is in progress,
the body it replaces, as the route would, unless the request says ``Cache-Control: no-cache``): a miss, an entry past its age limit, an unknown scenario or
distribution, a query it does not recognise, a remote store (whose revision needs a listing),
a ``HEAD``: all of these go on to the route, which renders, refreshes and reports errors in the
one error shape. So invalidation is the route's: when a new, re-processed, deleted or
re-baselined run moves the catalog's revision, the next read misses here and the route renders.
The route stays registered, so the OpenAPI schema documents the endpoint as before.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from urllib.parse import parse_qsl

from starlette.types import Scope, Send

from wavebench.web.cache import RenderCache
from wavebench.web.conditional import Wire, accepts_gzip, etag_matches, wants_current, wire

log = logging.getLogger(__name__)

#: Fingerprint meaning "do not answer here": the request goes on to the route.
PASS = object()


@dataclass(frozen=True)
class CachedRead:
    """One cache-backed read: ``GET {prefix}{key}?{param}=VALUE`` with no other query.

    Attributes:
        name: label of its hit count in ``FastReads.hits``.
        prefix: the path up to the one variable segment, e.g. ``/api/v1/leaderboard/``.
        cache: the render cache the route fills.
        key: (segment, param value) → the route's cache key.
        fingerprint: segment → the route's fingerprint of a valid entry, or ``PASS`` to leave
            this request to the route (called per request: must take microseconds).
        param: the one query parameter the route reads; ``default`` when it is absent.
        media_type: content type the route sends.
    """

    name: str
    prefix: str
    cache: RenderCache
    key: Callable[[str, str], Hashable]
    fingerprint: Callable[[str], object]
    param: str
    default: str
    media_type: str


class FastReads:
    """Sends fresh cache hits of ``reads`` itself; :class:`wavebench.web.app.LeaderboardApp` asks it first.

    Args:
        reads: the cache-backed reads to answer.
        hits: counts answers sent here, by read name (how tests and operators see it work).
        pass_origin: leave requests with an ``Origin`` header to the app (whose CORS middleware
            adds the headers such a request needs).
    """

    def __init__(self, reads: Sequence[CachedRead], hits: Counter | None = None, pass_origin: bool = False) -> None:
        self.reads = tuple(reads)
        self.hits = hits if hits is not None else Counter()
        self.pass_origin = pass_origin

    async def answer(self, scope: Scope, send: Send) -> bool:
        """Send the answer to ``scope`` when it is a fresh hit; False (nothing sent) otherwise."""
        if scope["type"] != "http" or scope["method"] != "GET":
            return False
        try:
            found = self._find(scope)
        except Exception:  # e.g. the catalog is unreadable: the route reports it in the error shape
            log.exception("fast read of %s failed; left to the route", scope["path"])
            return False
        if found is None:
            return False
        await send({"type": "http.response.start", "status": found.status, "headers": found.headers})
        await send({"type": "http.response.body", "body": found.body})
        return True

    def _find(self, scope: Scope) -> Wire | None:
        path: str = scope["path"]
        for read in self.reads:
            if not path.startswith(read.prefix):
                continue
            segment = path[len(read.prefix):]
            if not segment or "/" in segment or scope.get("root_path"):
                return None
            value = _only_param(scope["query_string"], read.param, read.default)
            if value is None:
                return None
            fingerprint = read.fingerprint(segment)
            if fingerprint is PASS:
                return None
            accept_encoding = if_none_match = cache_control = b""
            for name, header in scope["headers"]:  # the first of repeated headers, as Starlette reads them
                if name == b"accept-encoding" and not accept_encoding:
                    accept_encoding = header
                elif name == b"if-none-match" and not if_none_match:
                    if_none_match = header
                elif name == b"cache-control" and not cache_control:
                    cache_control = header
                elif name == b"origin" and self.pass_origin:
                    return None
            rendered = read.cache.fresh(read.key(segment, value), fingerprint, _current(cache_control))
            if rendered is None:
                return None
            not_modified = bool(if_none_match) and etag_matches(
                if_none_match.decode("latin-1"), (rendered.etag, rendered.gzip_etag))
            self.hits[read.name] += 1
            return wire(rendered, _gzip_ok(accept_encoding), not_modified, read.media_type)
        return None


@lru_cache(maxsize=256)
def _gzip_ok(accept_encoding: bytes) -> bool:
    # Browsers send one of a handful of values; parsing each once is enough.
    return accepts_gzip(accept_encoding.decode("latin-1"))


@lru_cache(maxsize=256)
def _current(cache_control: bytes) -> bool:
    return wants_current(cache_control)


@lru_cache(maxsize=256)
def _only_param(query_string: bytes, param: str, default: str) -> str | None:
    """The value of ``param`` when it is the whole query (decoded as Starlette does), ``default``
    for no query, None for anything else (left to the route, which validates it)."""
    if not query_string:
        return default
    pairs = parse_qsl(query_string.decode("latin-1"), keep_blank_values=True)
    if len(pairs) != 1 or pairs[0][0] != param:
        return None
    return pairs[0][1]
