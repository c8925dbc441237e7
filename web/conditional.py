"""Conditional, content-negotiated responses for pre-rendered bodies (:class:`wavebench.web.cache.Rendered`).

A leaderboard's JavaScript re-reads the same JSON whenever the page is opened or the
distribution changes, and a client polling for new results does the same. Each response
carries a strong ETag and ``Cache-Control: no-cache`` (store it, but ask before reusing), so a
repeated read of an unchanged leaderboard is a ``304`` with no body. Bodies go out gzipped
when the client accepts it: 50 kB instead of 0.5 MB for 1,000 runs.
"""

from __future__ import annotations

from dataclasses import dataclass

from fastapi import Request, Response

from wavebench.web import security
from wavebench.web.cache import Rendered

#: Headers of every cached response: caches must revalidate, and the body varies with encoding.
_CACHE_HEADERS = {"Cache-Control": "no-cache", "Vary": "Accept-Encoding"}


def accepts_gzip(accept_encoding: str) -> bool:
    """Whether an ``Accept-Encoding`` header value admits gzip (RFC 9110 §12.5.3).

    ``gzip`` or ``*`` with a quality above zero admits it; ``gzip;q=0`` refuses it even when
    ``*`` is listed.
    """
    wildcard = False
    for item in accept_encoding.split(","):
        name, _, params = item.strip().partition(";")
        name = name.strip().lower()
        if name not in ("gzip", "x-gzip", "*"):
            continue
        q = 1.0
        for param in params.split(";"):
            key, _, value = param.strip().partition("=")
            if key.strip().lower() == "q":
                try:
                    q = float(value)
                except ValueError:
                    q = 0.0
        if name == "*":
            wildcard = q > 0
        else:
            return q > 0
    return wildcard


def wants_current(cache_control: str | bytes | None) -> bool:
    """Whether a request's ``Cache-Control`` holds ``no-cache`` (RFC 9111 §5.2.1.4): the client
    wants the current revision itself, not the body a render in progress replaces."""
    if not cache_control:
        return False
    if isinstance(cache_control, bytes):
        cache_control = cache_control.decode("latin-1")
    return any(d.strip().partition("=")[0].strip().lower() == "no-cache" for d in cache_control.split(","))


def etag_matches(if_none_match: str, etags: tuple[str, ...]) -> bool:
    """Whether an ``If-None-Match`` value names one of ``etags`` (weak comparison, or ``*``)."""
    if if_none_match.strip() == "*":
        return True
    sent = {tag.strip().removeprefix("W/") for tag in if_none_match.split(",")}
    return any(tag in sent for tag in etags)


def cached_response(request: Request, rendered: Rendered, media_type: str = "application/json") -> Response:
    """The response for a pre-rendered body: ``304`` when the client holds it, else the bytes.

    Either encoding's ETag counts as a match, since both name the same content.
    """
    gzipped = accepts_gzip(request.headers.get("accept-encoding", ""))
    not_modified = etag_matches(request.headers.get("if-none-match", ""), (rendered.etag, rendered.gzip_etag))
    return _response(rendered, gzipped, not_modified, media_type)


def wire(rendered: Rendered, gzipped: bool, not_modified: bool, media_type: str) -> Wire:
    """What :func:`cached_response` sends for this choice, built once per rendered body.

    :mod:`wavebench.web.fastpath` sends these bytes itself; building them with the very code the routes
    use keeps both answers identical, header for header.
    """
    choice = (gzipped, not_modified, media_type)
    found = rendered.wires.get(choice)
    if found is None:
        response = _response(rendered, gzipped, not_modified, media_type)
        # The security headers are part of the stored answer: the fast path sends it as it is.
        found = rendered.wires[choice] = Wire(response.status_code, (*response.raw_headers, *security.HEADERS),
                                              bytes(response.body))
    return found


@dataclass(frozen=True)
class Wire:
    """A ready-to-send answer: status, raw ASGI headers and body."""

    status: int
    headers: tuple[tuple[bytes, bytes], ...]
    body: bytes


def _response(rendered: Rendered, gzipped: bool, not_modified: bool, media_type: str) -> Response:
    etag = rendered.gzip_etag if gzipped else rendered.etag
    headers = {**_CACHE_HEADERS, "ETag": etag}
    if not_modified:
        return Response(status_code=304, headers=headers)
    if gzipped:
        return Response(rendered.gzipped, media_type=media_type, headers={**headers, "Content-Encoding": "gzip"})
    return Response(rendered.body, media_type=media_type, headers=headers)
