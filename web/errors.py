"""One JSON error shape for every failure, and an HTML page for browsers.

Every error leaves the app as ``{"error": {"code", "message", "problems": [...]}}``
(:meth:`wavebench.core.errors.WavebenchError.to_dict`) with the error's HTTP status: our own errors,
FastAPI's request validation errors, unknown routes and unexpected exceptions alike. A browser
asking for an HTML page gets the same message rendered as a page. An error with ``retry_after_s``
(429, and 503 when the store or queue cannot be reached) carries ``Retry-After``.
"""

from __future__ import annotations

import logging
import math

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from pydantic import ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException

from wavebench.core.errors import InvalidInput, Problem, WavebenchError
from wavebench.pipeline.store import StoreUnavailable, unreachable
from wavebench.web.paths import API_ROOT

log = logging.getLogger(__name__)


class HttpError(WavebenchError):
    """A routing-level failure (unknown path, wrong method) carried in our error shape."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.code = {404: "not_found", 405: "method_not_allowed"}.get(status, f"http_{status}")


def problems_from_validation(errors: list[dict], skip: tuple[str, ...] = ("body", "query", "path")) -> list[Problem]:
    """Problems naming the offending field (as ``column``) of a pydantic/FastAPI validation error."""
    problems = []
    for err in errors:
        loc = [str(p) for p in err.get("loc", ()) if str(p) not in skip]
        problems.append(Problem(message=err.get("msg", "invalid value"), column=".".join(loc) or None))
    return problems


def invalid_from_validation(exc: ValidationError, what: str) -> InvalidInput:
    """An InvalidInput naming every bad field of a pydantic ValidationError."""
    problems = problems_from_validation(exc.errors())
    fields = ", ".join(p.column for p in problems if p.column) or what
    return InvalidInput(f"invalid {what}: {fields}", problems)


def _wants_html(request: Request) -> bool:
    path = request.url.path
    if path.startswith((f"{API_ROOT}/", "/vendor/", "/static/")) or path.endswith(".json"):  # any API version
        return False
    return "text/html" in request.headers.get("accept", "")


def render(request: Request, error: WavebenchError) -> Response:
    """The error as JSON, or as an HTML page when a browser asked for a page."""
    headers = {"Retry-After": str(max(1, math.ceil(error.retry_after_s)))} if hasattr(error, "retry_after_s") else None
    if _wants_html(request):
        templates = request.app.state.templates
        return templates.TemplateResponse(request, "error.html",
                                          {"status": error.status, "message": error.message, "json_url": None},
                                          status_code=error.status, headers=headers)
    return JSONResponse(error.to_dict(), status_code=error.status, headers=headers)


def install(app: FastAPI) -> None:
    """Register the handlers that map every exception onto the one error shape."""

    @app.exception_handler(WavebenchError)
    async def _ours(request: Request, exc: WavebenchError) -> Response:
        return render(request, exc)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> Response:
        problems = problems_from_validation(list(exc.errors()))
        fields = ", ".join(p.column for p in problems if p.column) or "request"
        return render(request, InvalidInput(f"invalid request: {fields}", problems))

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> Response:
        message = exc.detail if isinstance(exc.detail, str) else "request failed"
        if exc.status_code == 404:
            message = f"no such page or endpoint: {request.url.path}"
        return render(request, HttpError(exc.status_code, message))

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> Response:
        if unreachable(exc):  # the store or queue is away: a 503 the client may retry, not a bug
            log.warning("%s %s: the store is unreachable: %s: %s", request.method, request.url.path,
                        type(exc).__name__, exc)
            return render(request, StoreUnavailable(f"the run store could not be reached ({type(exc).__name__}); "
                                                    "try again later"))
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return render(request, WavebenchError(f"internal error ({type(exc).__name__})"))
