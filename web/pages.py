"""HTML pages. Each renders from the same view function as its JSON twin (linked in the footer);
the interactive parts (tables, plots, polling) are drawn in the browser from that JSON."""

from __future__ import annotations

from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import HTMLResponse
from fastapi.templating import Jinja2Templates

from wavebench.core.errors import InvalidInput
from wavebench.core.scenarios import SCENARIOS, get_scenario
from wavebench.energy.distributions import DEFAULT_DISTRIBUTION
from wavebench.web import views
from wavebench.web.api import MAX_COMPARED
from wavebench.web.cache import RenderCache
from wavebench.web.conditional import cached_response
from wavebench.web.deps import PageCacheDep, PipelineDep, TemplatesDep
from wavebench.web.fastpath import CachedRead
from wavebench.web.paths import API_PREFIX


def _page(request: Request, templates: Jinja2Templates, template: str, json_url: str | None,
          **context) -> HTMLResponse:
    return templates.TemplateResponse(request, template, {"json_url": json_url, **context})


def _html(request: Request, templates: Jinja2Templates, template: str, json_url: str | None, **context) -> str:
    return templates.get_template(template).render({"request": request, "json_url": json_url, **context})


def create_router() -> APIRouter:
    """The page routes (not part of the OpenAPI schema: their twins under the API prefix are)."""
    router = APIRouter(include_in_schema=False)

    @router.get("/", response_class=HTMLResponse)
    def home(request: Request, templates: TemplatesDep, pipeline: PipelineDep) -> HTMLResponse:
        return _page(request, templates, "home.html", f"{API_PREFIX}/scenarios",
                     scenarios=views.scenarios(pipeline))

    # The page holds no catalog data (its table is filled in the browser from the JSON twin), so
    # it is rendered once per scenario and known distribution and served as bytes on the event loop.
    @router.get("/leaderboard/{scenario_id}", response_class=HTMLResponse)
    async def leaderboard(request: Request, templates: TemplatesDep, pages: PageCacheDep, scenario_id: str,
                          distribution: str = Query(DEFAULT_DISTRIBUTION)) -> Response:
        scenario = get_scenario(scenario_id)
        api_url = f"{API_PREFIX}/leaderboard/{scenario_id}"
        known = views.distributions()

        def render() -> bytes:
            return _html(request, templates, "leaderboard.html", f"{api_url}?distribution={distribution}",
                         scenario=scenario, distributions=known,
                         distribution_id=distribution, api_url=api_url).encode()

        if distribution not in {d.id for d in known}:  # not cached: the key space stays bounded
            return HTMLResponse(render())
        rendered = pages.get(_page_key(scenario_id, distribution), None, render)
        return cached_response(request, rendered, media_type="text/html; charset=utf-8")

    @router.get("/entries/{entry_id}", response_class=HTMLResponse)
    def entry(request: Request, templates: TemplatesDep, pipeline: PipelineDep, entry_id: str,
              distribution: str = Query(DEFAULT_DISTRIBUTION)) -> HTMLResponse:
        detail = views.entry(pipeline, entry_id, distribution)  # 404 page for an unknown entry
        return _page(request, templates, "entry.html",
                     f"{API_PREFIX}/entries/{entry_id}?distribution={distribution}", entry=detail)

    @router.get("/runs/{run_id}", response_class=HTMLResponse)
    def run(request: Request, templates: TemplatesDep, pipeline: PipelineDep, run_id: str) -> HTMLResponse:
        pipeline.get_run(run_id)  # 404 page for an unknown run
        return _page(request, templates, "run.html", f"{API_PREFIX}/runs/{run_id}", run_id=run_id)

    @router.get("/compare", response_class=HTMLResponse)
    def compare(request: Request, templates: TemplatesDep, runs: str = Query("")) -> HTMLResponse:
        run_ids = list(dict.fromkeys(r.strip() for r in runs.split(",") if r.strip()))[:MAX_COMPARED]
        if len(run_ids) < 2:
            raise InvalidInput("compare needs two or more runs: /compare?runs=ID1,ID2")
        return _page(request, templates, "compare.html", f"{API_PREFIX}/compare?runs={','.join(run_ids)}",
                     run_ids=run_ids)

    @router.get("/submit", response_class=HTMLResponse)
    def submit(request: Request, templates: TemplatesDep) -> HTMLResponse:
        return _page(request, templates, "submit.html", f"{API_PREFIX}/scenarios", scenarios=list(SCENARIOS.values()))

    return router


def _page_key(scenario_id: str, distribution: str) -> tuple[str, str, str]:
    return "leaderboard", scenario_id, distribution


def fast_leaderboard_page(cache: RenderCache) -> CachedRead:
    """The leaderboard page's cache hits, for :class:`wavebench.web.fastpath.FastReads` to answer."""
    return CachedRead(name="leaderboard page", prefix="/leaderboard/", cache=cache, key=_page_key,
                      fingerprint=lambda _scenario: None, param="distribution", default=DEFAULT_DISTRIBUTION,
                      media_type="text/html; charset=utf-8")
