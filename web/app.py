"""The leaderboard web service: ``create_app(settings)`` builds a FastAPI app around one pipeline.

There is no module-level app. ``wavebench serve`` hands uvicorn the factory; tests and the
benchmark call it with their own settings. The app's lifespan starts the pipeline's embedded
queue consumer (when ``settings.run_consumer``) and stops it on shutdown, so a single process
accepts uploads, processes them and serves the results.
"""

from __future__ import annotations

import asyncio
from collections import Counter
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.staticfiles import StaticFiles
from fastapi.templating import Jinja2Templates
from starlette.types import Message, Receive, Scope, Send

from wavebench.pipeline.service import Pipeline, create_pipeline
from wavebench.web import api, apidocs, errors, pages, vendor
from wavebench.web.auth import TokenStore
from wavebench.web.cache import RenderCache
from wavebench.web.fastpath import FastReads
from wavebench.web.paths import API_PREFIX
from wavebench.web.ratelimit import RateLimiter
from wavebench.web.schemas import ErrorResponse
from wavebench.web.security import with_headers
from wavebench.web.settings import WebSettings

_HERE = Path(__file__).parent


class LeaderboardApp(FastAPI):
    """FastAPI with :class:`wavebench.web.fastpath.FastReads` asked first, in front of all middleware.

    Attributes:
        fast_reads: answers fresh cache hits of the hot reads; None sends everything through
            FastAPI.
    """

    fast_reads: FastReads | None = None

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and scope["method"] == "HEAD":
            # HEAD is the GET without its body (RFC 9110, 9.3.2): every GET route answers it with
            # the same status and headers. A copy of the scope: uvicorn reads its own to know that
            # it must not send a body either.
            scope, send = {**scope, "method": "GET"}, _without_body(send)
        # The fast path's stored answers carry the security headers already (conditional.wire);
        # everything FastAPI answers gets them on the way out.
        if self.fast_reads is None or not await self.fast_reads.answer(scope, send):
            await super().__call__(scope, receive, with_headers(send) if scope["type"] == "http" else send)

    def openapi(self) -> dict:
        """FastAPI's document with the error answers the app really gives (:func:`apidocs.complete`)."""
        if self.openapi_schema is None:
            self.openapi_schema = apidocs.complete(super().openapi())
        return self.openapi_schema


def _without_body(send: Send) -> Send:
    """``send`` that keeps the response start and drops every byte of the body."""
    async def sending(message: Message) -> None:
        if message["type"] == "http.response.body":
            if message.get("more_body", False):
                return
            message = {"type": "http.response.body", "body": b"", "more_body": False}
        await send(message)
    return sending


def create_app(settings: WebSettings | None = None, pipeline: Pipeline | None = None) -> LeaderboardApp:
    """Build the web app.

    Args:
        settings: validated settings; read from ``WAVEBENCH_*`` environment variables when None.
        pipeline: an existing pipeline to serve (it is then not closed on shutdown); built from
            ``settings`` when None.

    Returns:
        The FastAPI application, with ``app.state.pipeline``, ``app.state.tokens``,
        ``app.state.settings`` and ``app.state.fast_read_hits`` (answers sent by
        :mod:`wavebench.web.fastpath`, by read) set.
    """
    settings = settings or WebSettings()
    owned = pipeline is None
    pipeline = pipeline or create_pipeline(settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if settings.run_consumer:
            pipeline.start_consumer()
        try:
            yield
        finally:
            if settings.run_consumer:
                pipeline.stop_consumer()
            if owned:
                pipeline.close()

    app = LeaderboardApp(
        title="wavebench leaderboard",
        summary="Upload traffic trajectories, rank CAV controllers by fleet fuel economy, plot the waves.",
        version="1",
        lifespan=lifespan,
        docs_url=None, redoc_url=None,  # served offline, under the CSP, by wavebench.web.apidocs
        responses={404: {"model": ErrorResponse}},
    )
    app.state.settings = settings
    app.state.pipeline = pipeline
    app.state.tokens = TokenStore.in_data_dir(settings.data_dir)
    app.state.leaderboards = RenderCache()
    app.state.pages = RenderCache()  # pages without catalog data, rendered once
    app.state.templates = Jinja2Templates(directory=_HERE / "templates")
    app.state.templates.env.globals["api_prefix"] = API_PREFIX  # the scripts read it from the page
    app.state.fast_read_hits = Counter()
    # Received uploads checked and stored at once (web/settings.py, uploads_at_once).
    app.state.upload_slots = asyncio.Semaphore(settings.uploads_at_once)
    app.state.write_limits = {"token": RateLimiter(settings.write_limit_per_minute_token, "token"),
                              "address": RateLimiter(settings.write_limit_per_minute_address, "address")}
    if settings.fast_reads:
        app.fast_reads = FastReads([api.fast_leaderboard(pipeline, app.state.leaderboards),
                                    pages.fast_leaderboard_page(app.state.pages)],
                                   hits=app.state.fast_read_hits, pass_origin=bool(settings.cors_origins))
    if settings.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins, allow_methods=["GET"])
    errors.install(app)
    app.include_router(api.create_router())
    app.include_router(pages.create_router())
    app.include_router(vendor.create_router())
    app.include_router(apidocs.create_router())
    app.mount("/static", StaticFiles(directory=_HERE / "static"), name="static")
    return app
