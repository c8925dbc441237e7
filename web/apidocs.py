"""The API's documentation: the OpenAPI document made true to the answers, and its two readers.

FastAPI documents a ``422`` on every operation with parameters or a body, but this service
answers request validation with ``400`` in its one error shape (:mod:`wavebench.web.errors`);
:func:`complete` replaces those ``422`` entries by the ``400`` really sent and drops the
validation-error schemas nobody returns. A ``GET`` also refuses unknown query parameters with
``400`` (:func:`wavebench.web.api.known_query_only`), so every ``GET`` declares it.

Swagger UI (``/docs``) and ReDoc (``/redoc``) are served from the installed ``fastapi-offline``
wheel (:mod:`wavebench.web.vendor`), never from a CDN, and without Google fonts. FastAPI's own
page builders start the readers with an inline ``<script>``, which the content security policy
forbids; these pages load ``/static/docs.js`` instead, so ``script-src 'self'`` holds here too.
Only the two pages get a slightly wider policy (:data:`DOCS_CONTENT_SECURITY_POLICY`): ReDoc
runs its search index in a Web Worker made from a ``blob:`` URL.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse

from wavebench.web.deps import TemplatesDep
from wavebench.web.security import CONTENT_SECURITY_POLICY

#: The policy of ``/docs`` and ``/redoc``: the site's, plus ``worker-src 'self' blob:`` for
#: ReDoc's search worker (a ``blob:`` script; without it ``worker-src`` falls back to
#: ``script-src 'self'`` and the search breaks). Scripts stay ``'self'`` only: no inline, no eval.
DOCS_CONTENT_SECURITY_POLICY = f"{CONTENT_SECURITY_POLICY}; worker-src 'self' blob:"

_ERROR_REF = "#/components/schemas/ErrorResponse"
_VALIDATION_SCHEMAS = ("HTTPValidationError", "ValidationError")


def complete(schema: dict[str, Any]) -> dict[str, Any]:
    """``schema`` (FastAPI's document, changed in place) with the error answers really given."""
    for path_item in schema.get("paths", {}).values():
        for method, operation in path_item.items():
            _declare_400(method, operation)
    components = schema.get("components", {}).get("schemas", {})
    for name in _VALIDATION_SCHEMAS:
        components.pop(name, None)
    return schema


def _declare_400(method: str, operation: dict[str, Any]) -> None:
    responses = operation.setdefault("responses", {})
    validated = responses.pop("422", None) is not None
    if validated or method == "get" or operation.get("requestBody") or operation.get("parameters"):
        responses.setdefault("400", {"description": "invalid request: the problems name each bad field "
                                                    "(an unknown query parameter too)"})
    for status, response in responses.items():  # every error has the one shape, declared or not
        if status.startswith(("4", "5")):
            response.setdefault("content", {"application/json": {"schema": {"$ref": _ERROR_REF}}})


def create_router() -> APIRouter:
    """``GET /docs`` (Swagger UI) and ``GET /redoc`` (ReDoc), reading ``/openapi.json``."""
    router = APIRouter(include_in_schema=False)

    def page(request: Request, templates: TemplatesDep, reader: str) -> HTMLResponse:
        response = templates.TemplateResponse(request, "apidocs.html", {
            "reader": reader, "openapi_url": request.app.openapi_url, "title": request.app.title})
        response.headers["Content-Security-Policy"] = DOCS_CONTENT_SECURITY_POLICY
        return response

    # Plain functions (the thread pool): only the hot reads are kept on the event loop.
    @router.get("/docs", response_class=HTMLResponse)
    def swagger_ui(request: Request, templates: TemplatesDep) -> HTMLResponse:
        return page(request, templates, "swagger")

    @router.get("/redoc", response_class=HTMLResponse)
    def redoc(request: Request, templates: TemplatesDep) -> HTMLResponse:
        return page(request, templates, "redoc")

    return router
