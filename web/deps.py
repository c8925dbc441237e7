"""Typed dependencies of the routes: each part of the app a handler needs, asked for by type.

:func:`wavebench.web.app.create_app` keeps the app's parts on ``app.state``; handlers declare what
they need instead of reading that state themselves::

    def get_run(pipeline: PipelineDep, run_id: str) -> RunView: ...
    def delete_run(pipeline: PipelineDep, cache: LeaderboardCacheDep, run_id: str, _: Admin) -> Response: ...

The getters are ``async def`` on purpose: FastAPI runs a plain ``def`` dependency in its thread
pool, and a thread hand-off per getter would move work of the event-loop routes (the leaderboard,
its page) off the loop and cost more than their answer. They only read an attribute, so they
never block. The token checks (:func:`wavebench.web.auth.require_submitter`,
:func:`~wavebench.web.auth.require_admin`) stay plain functions: they read SQLite, so they run in
the thread pool, as before. :mod:`wavebench.web.fastpath` is plain ASGI in front of all this and
keeps its own references.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request
from fastapi.templating import Jinja2Templates

from wavebench.pipeline.service import Pipeline
from wavebench.web.auth import Principal, require_admin, require_submitter
from wavebench.web.cache import RenderCache
from wavebench.web.settings import WebSettings


async def get_pipeline(request: Request) -> Pipeline:
    """The pipeline the app serves."""
    return request.app.state.pipeline


async def get_settings(request: Request) -> WebSettings:
    """The app's validated settings."""
    return request.app.state.settings


async def get_leaderboard_cache(request: Request) -> RenderCache:
    """Rendered leaderboard JSON, by (scenario, distribution); cleared by the admin actions."""
    return request.app.state.leaderboards


async def get_page_cache(request: Request) -> RenderCache:
    """Rendered pages without catalog data (the leaderboard page)."""
    return request.app.state.pages


async def get_templates(request: Request) -> Jinja2Templates:
    """The page templates."""
    return request.app.state.templates


PipelineDep = Annotated[Pipeline, Depends(get_pipeline)]
SettingsDep = Annotated[WebSettings, Depends(get_settings)]
LeaderboardCacheDep = Annotated[RenderCache, Depends(get_leaderboard_cache)]
PageCacheDep = Annotated[RenderCache, Depends(get_page_cache)]
TemplatesDep = Annotated[Jinja2Templates, Depends(get_templates)]

#: The holder of any valid token (401 without one).
Submitter = Annotated[Principal, Depends(require_submitter)]

#: The holder of a valid admin token (401 without a valid token, 403 for a submitter's).
Admin = Annotated[Principal, Depends(require_admin)]


def _limited(request: Request, principal: Principal) -> Principal:
    limits = request.app.state.write_limits
    limits["address"].take(request.client.host if request.client else "-")
    limits["token"].take(principal.name)
    return principal


async def limited_submitter(request: Request, principal: Submitter) -> Principal:
    """:data:`Submitter`, within the write rate limits of its token and address (429 beyond).

    ``async``: the buckets are memory and a short lock, no thread hand-off is worth it."""
    return _limited(request, principal)


async def limited_admin(request: Request, principal: Admin) -> Principal:
    """:data:`Admin`, within the write rate limits of its token and address (429 beyond)."""
    return _limited(request, principal)


#: A submitter making a write: counted against the rate limits.
WritingSubmitter = Annotated[Principal, Depends(limited_submitter)]
#: An admin making a write: counted against the rate limits.
WritingAdmin = Annotated[Principal, Depends(limited_admin)]
