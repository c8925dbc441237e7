"""Security headers on every response: FastAPI's through :func:`with_headers`, the fast path's
stored in its ready-made answers (``wavebench.web.conditional``).

- ``Content-Security-Policy``: scripts, styles, fonts, images and requests only from this server
  (the vendored Plotly.js and DataTables come from ``/static``); no plugins, no ``<base>``, no
  framing, forms post only here. Styles may be inline because Plotly.js writes its own
  stylesheet at run time; images may be ``data:``/``blob:`` URLs (Plotly's icons and downloads).
  ``/docs`` and ``/redoc`` send their own policy, this one plus ``worker-src 'self' blob:`` for
  ReDoc's search worker (:data:`wavebench.web.apidocs.DOCS_CONTENT_SECURITY_POLICY`).
- ``X-Content-Type-Options: nosniff``: a browser never reinterprets an answer (an uploaded CSV
  served back as HTML, say).
- ``X-Frame-Options: DENY`` for browsers that predate ``frame-ancestors``.
- ``Referrer-Policy: same-origin``: run ids in URLs do not leak to other sites.
"""

from __future__ import annotations

from starlette.types import Message, Send

CONTENT_SECURITY_POLICY = (
    "default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; "
    "font-src 'self' data:; connect-src 'self'; object-src 'none'; base-uri 'none'; frame-ancestors 'none'; "
    "form-action 'self'"
)

#: Added to every response that does not set the header itself.
HEADERS: tuple[tuple[bytes, bytes], ...] = (
    (b"content-security-policy", CONTENT_SECURITY_POLICY.encode()),
    (b"x-content-type-options", b"nosniff"),
    (b"x-frame-options", b"DENY"),
    (b"referrer-policy", b"same-origin"),
)


def with_headers(send: Send) -> Send:
    """``send`` with :data:`HEADERS` added to the response start."""
    async def sending(message: Message) -> None:
        if message["type"] == "http.response.start":
            present = {name.lower() for name, _ in message.get("headers", [])}
            extra = [h for h in HEADERS if h[0] not in present]
            if extra:
                message = {**message, "headers": [*message.get("headers", []), *extra]}
        await send(message)
    return sending
