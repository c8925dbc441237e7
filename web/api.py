"""The JSON API: uploads, runs, entries, leaderboards, plot data and scenarios.

Reading is public (a re-processing job's progress too); submitting needs a token and changing
what others see (baselines, re-processing, deleting) an admin token (:mod:`wavebench.web.auth`). Every response has a model, so the
OpenAPI schema at ``/openapi.json`` documents each shape; every error has the one shape of
:mod:`wavebench.web.errors`. Pipeline calls block (files, SQLite, DuckDB), so the handlers are plain
functions that FastAPI runs in its thread pool, except the upload, which streams the body
asynchronously first, and the leaderboard, which answers from its cache on the event loop.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.routing import APIRoute

from wavebench.core.errors import InvalidInput, Problem
from wavebench.energy.distributions import DEFAULT_DISTRIBUTION
from wavebench.pipeline.provenance import read_record
from wavebench.pipeline.records import RunStatus
from wavebench.pipeline.service import Pipeline
from wavebench.web import exports, plots, views
from wavebench.web.cache import RenderCache
from wavebench.web.conditional import cached_response, wants_current
from wavebench.web.deps import LeaderboardCacheDep, PipelineDep, SettingsDep, WritingAdmin, WritingSubmitter
from wavebench.web.fastpath import PASS, CachedRead
from wavebench.web.paths import API_PREFIX
from wavebench.web.schemas import (
    Accepted,
    Comparison,
    DistributionView,
    EntryDetail,
    ErrorResponse,
    JobView,
    Leaderboard,
    ReprocessAccepted,
    ReprocessRequest,
    RunBrief,
    RunView,
    ScenarioView,
)
from wavebench.web.submission import FIELDS, metadata_from_fields
from wavebench.web.upload import receive

_AUTH = {401: {"model": ErrorResponse, "description": "no or invalid token"}}
_ADMIN = {**_AUTH, 403: {"model": ErrorResponse, "description": "the token is not an admin token"}}
_NOT_FOUND = {404: {"model": ErrorResponse, "description": "no such run"}}

#: Most runs a comparison shows side by side.
MAX_COMPARED = 6

#: The upload's metadata fields as the OpenAPI document describes them (form fields, or query
#: parameters of a raw body); one entry per name of :data:`wavebench.web.submission.FIELDS`.
_FIELD_DOCS: dict[str, tuple[dict[str, Any], str]] = {
    "scenario_id": ({"type": "string"}, "standard scenario id, e.g. highway-1lane-v1 (or from the file's "
                                        "wavebench.run record)"),
    "scenario": ({"type": "string"}, "the same as scenario_id"),
    "controller": ({"type": "string"}, "controller name, e.g. follower-stopper"),
    "params": ({"type": "string"}, "controller parameters as a JSON object, e.g. {\"v_des\": 5}"),
    "param": ({"type": "array", "items": {"type": "string"}}, "one controller parameter as K=V; repeatable"),
    "penetration": ({"type": "number", "minimum": 0, "maximum": 1}, "requested share of automated vehicles"),
    "engine": ({"type": "string"}, "simulation engine, e.g. numpy or sumo"),
    "engine_version": ({"type": "string"}, "version of the engine"),
    "seed": ({"type": "integer"}, "random seed of the run"),
    "is_baseline": ({"type": "boolean"}, "the scenario's new baseline (admin token only)"),
    "format": ({"type": "string"}, "input format (csv, parquet, fcd-xml, ...); detected when left out"),
    "notes": ({"type": "string"}, "free text"),
    "filename": ({"type": "string"}, "the file's name (a label only; its extension may tell the format)"),
}
_FIELDS_DOCUMENTED = {name: _FIELD_DOCS[name] for name in FIELDS}  # a field without a doc fails here
_UPLOAD_OPENAPI: dict[str, Any] = {
    "requestBody": {"required": True, "content": {
        "multipart/form-data": {
            "schema": {"type": "object", "required": ["file"], "additionalProperties": False, "properties": {
                "file": {"type": "string", "format": "binary", "description": "the trajectory file"},
                **{name: {**schema, "description": text} for name, (schema, text) in _FIELDS_DOCUMENTED.items()},
            }},
        },
        "application/octet-stream": {
            "schema": {"type": "string", "format": "binary",
                       "description": "the trajectory file itself; metadata in the query parameters"}},
    }},
    "parameters": [{"name": name, "in": "query", "required": False, "description": f"{text} (raw body only)",
                    "schema": schema, **({"style": "form", "explode": True} if schema["type"] == "array" else {})}
                   for name, (schema, text) in _FIELDS_DOCUMENTED.items()],
}


def _query_names(route: APIRoute) -> frozenset[str]:  # a few attribute reads: not worth a cache
    names, todo = set(), [route.dependant]
    while todo:  # the route's own query parameters and its dependencies'
        dependant = todo.pop()
        names.update(p.alias for p in dependant.query_params)
        todo.extend(dependant.dependencies)
    return frozenset(names)


async def known_query_only(request: Request) -> None:
    """Refuse a ``GET`` (or ``HEAD``) with query parameters its route does not take.

    A misspelt filter (``?scenaro=...``) would otherwise be ignored and answer with everything.

    Raises:
        InvalidInput: naming each unknown parameter (as the problem's ``column``).
    """
    route = request.scope.get("route")
    if request.method != "GET" or not isinstance(route, APIRoute):
        return
    unknown = sorted(set(request.query_params) - _query_names(route))
    if unknown:
        known = ", ".join(sorted(_query_names(route))) or "none"
        raise InvalidInput(f"unknown query parameter(s): {', '.join(unknown)} (this endpoint takes: {known})",
                           [Problem("unknown query parameter", column=name) for name in unknown])


def create_router() -> APIRouter:
    """``/healthz`` and the JSON routes, all under :data:`wavebench.web.paths.API_PREFIX`."""
    router = APIRouter()

    @router.get("/healthz", tags=["service"], summary="Liveness check", dependencies=[Depends(known_query_only)])
    async def healthz() -> dict[str, str]:  # on the event loop: alive even when the thread pool is busy
        return {"status": "ok"}

    api = APIRouter(prefix=API_PREFIX, dependencies=[Depends(known_query_only)])

    @api.get("/leaderboard/{scenario_id}", tags=["leaderboard"], response_model=Leaderboard,
             responses={304: {"description": "unchanged since the ETag sent in If-None-Match"},
                        404: {"model": ErrorResponse, "description": "unknown scenario or distribution"}},
             summary="The ranked entries of a scenario under a vehicle distribution",
             description=("Entries (the runs of one configuration over seeds) ranked by mean fleet mpg, each "
                          "with 95 % intervals, its rank band and the reproduction of its runs; `awaiting` "
                          "lists the runs awaiting re-processing, `rows` the ranked runs' KPI rows, and "
                          "`agreement` Kendall's tau between the ranking under fleet-mix-v1 and the ranking "
                          "under each other distribution."))
    async def leaderboard(request: Request, pipeline: PipelineDep, cache: LeaderboardCacheDep,
                          settings: SettingsDep, scenario_id: str,
                          distribution: str = Query(DEFAULT_DISTRIBUTION, description="vehicle distribution id")
                          ) -> Response:
        # Registered first after /healthz: routes are matched in order, and this is the most read.
        # A hit is answered on the event loop: the revision check costs microseconds on a local
        # store, and a thread hand-off would cost more than the answer. Remote stores are
        # synchronised first (store listings) and misses render (~0.3 s), both in a thread.
        key = _leaderboard_key(scenario_id, distribution)
        if pipeline.store.remote:
            revision = await run_in_threadpool(views.revision, pipeline, scenario_id)
        else:
            revision = views.revision(pipeline, scenario_id)

        def render() -> bytes:  # the agreement across distributions is cached beside it, once per revision
            return views.leaderboard(pipeline, scenario_id, distribution, cache, revision).model_dump_json().encode()

        # Cache-Control: no-cache asks for this revision itself, not the body a render replaces.
        current_only = wants_current(request.headers.get("cache-control"))
        wait_s = None if current_only else settings.render_wait_s
        rendered = (cache.peek(key, revision, render, current_only)
                    or await run_in_threadpool(cache.get, key, revision, render, wait_s))
        return cached_response(request, rendered)

    @api.get("/entries/{entry_id}", tags=["leaderboard"], response_model=EntryDetail,
             responses={404: {"model": ErrorResponse, "description": "no such entry or distribution"}},
             summary="An entry's runs (seeds) and its intervals as ranked")
    def get_entry(pipeline: PipelineDep, entry_id: str,
                  distribution: str = Query(DEFAULT_DISTRIBUTION, description="vehicle distribution id")
                  ) -> EntryDetail:
        return views.entry(pipeline, entry_id, distribution)

    @api.get("/scenarios", tags=["scenarios"], response_model=list[ScenarioView],
             summary="Standard scenarios, each with its baseline and number of runs")
    def scenarios(pipeline: PipelineDep) -> list[ScenarioView]:
        return views.scenarios(pipeline)

    @api.get("/distributions", tags=["scenarios"], response_model=list[DistributionView],
             summary="Vehicle distributions a leaderboard can be ranked under")
    def distributions() -> list[DistributionView]:
        return views.distributions()

    @api.post(
        "/runs", status_code=202, tags=["runs"], response_model=Accepted,
        openapi_extra=_UPLOAD_OPENAPI,
        responses={400: {"model": ErrorResponse, "description": "invalid metadata, file name or body: the "
                                                                "problems name each bad field"},
                   **_AUTH, 403: {"model": ErrorResponse, "description": "a baseline needs an admin token"},
                   413: {"model": ErrorResponse, "description": "the file is over the size limit"},
                   429: {"model": ErrorResponse, "description": "over the write rate limit: see Retry-After"},
                   503: {"model": ErrorResponse, "description": "the store, queue or catalog cannot take the upload "
                                                                "now; nothing was kept: retry after Retry-After"}},
        summary="Upload a trajectory with its metadata",
        description=(
            "Either `multipart/form-data` with a `file` part and metadata fields (`scenario_id`, "
            "`controller`, `params` as a JSON object or repeated `param=K=V`, `penetration`, `engine`, "
            "`engine_version`, `seed`, `is_baseline`, `format`, `notes`), or the file itself as the body "
            "with the same metadata as query parameters and its name in `filename`. The body is streamed "
            "to the store; the run is queued and processed in the background: follow `status_url`."
        ),
    )
    async def submit(request: Request, response: Response, pipeline: PipelineDep, settings: SettingsDep,
                     principal: WritingSubmitter) -> Accepted:
        upload = await receive(request, pipeline, settings.max_upload_bytes)
        try:
            # Receiving waits on the client, so it takes no turn (a slow client holds none up);
            # checking and storing are the work the turns bound.
            async with request.app.state.upload_slots:
                upload.spool.flush()
                found = await run_in_threadpool(read_record, upload.spool.path, upload.filename or "the upload")
                metadata = metadata_from_fields(upload.fields, upload.filename, principal, found)
                record = await run_in_threadpool(pipeline.submit_spool, upload.spool, metadata)
        finally:
            upload.close()
        status_url = f"{API_PREFIX}/runs/{record.run_id}"
        response.headers["Location"] = status_url
        return Accepted(run_id=record.run_id, status=record.status, status_url=status_url,
                        run_url=f"/runs/{record.run_id}")

    @api.get("/runs", tags=["runs"], response_model=list[RunBrief], summary="Runs, newest first",
             description=("Filtered by scenario, status and submitter, a page of `limit` runs from `offset`; "
                          "`X-Total-Count` says how many runs match the filters in all."),
             responses={200: {"headers": {"X-Total-Count": {
                 "description": "runs matching the filters, over all pages", "schema": {"type": "integer"}}}}})
    def list_runs(response: Response, pipeline: PipelineDep,
                  scenario: str | None = Query(None, description="scenario id"),
                  status: RunStatus | None = Query(None, description="run status"),
                  submitter: str | None = Query(None, description="the submitting token's name"),
                  limit: int = Query(200, ge=1, le=5000, description="most runs answered"),
                  offset: int = Query(0, ge=0, description="runs skipped, newest first")) -> list[RunBrief]:
        records = pipeline.list_runs(scenario_id=scenario, status=status)
        if submitter is not None:
            records = [r for r in records if r.metadata.submitter == submitter]
        response.headers["X-Total-Count"] = str(len(records))
        return [views.brief(r) for r in records[offset:offset + limit]]

    @api.get("/runs/{run_id}", tags=["runs"], response_model=RunView, responses=_NOT_FOUND,
             summary="A run's status (queued, processing, done, rejected with reasons) and KPIs")
    def get_run(pipeline: PipelineDep, run_id: str) -> RunView:
        return views.run(pipeline, run_id)

    @api.post("/runs/{run_id}/baseline", tags=["admin"], response_model=RunView,
              responses={**_ADMIN, **_NOT_FOUND}, summary="Make a done run its scenario's baseline")
    def set_baseline(pipeline: PipelineDep, cache: LeaderboardCacheDep, run_id: str, _: WritingAdmin) -> RunView:
        pipeline.set_baseline(run_id)
        cache.clear()
        return views.run(pipeline, run_id)

    @api.post("/runs/{run_id}/reprocess", status_code=202, tags=["admin"], response_model=ReprocessAccepted,
              responses={**_ADMIN, **_NOT_FOUND}, summary="Queue the recomputation of a run's results from its raw upload",
              description=("The run is queued for re-processing whatever its versions, as a job of one run "
                           "(`POST /reprocess` with `run_id`); the answer is the run as it is now with the "
                           "job's id, and `Location` names the job to follow. The leaderboard shows the new "
                           "results once the run is done."))
    def reprocess(response: Response, pipeline: PipelineDep, run_id: str, _: WritingAdmin) -> ReprocessAccepted:
        job = pipeline.start_reprocess(run_id=run_id)
        job_url = _job_url(job["job_id"])
        response.headers["Location"] = job_url
        return ReprocessAccepted(**views.run(pipeline, run_id).model_dump(), job_id=job["job_id"], job_url=job_url)

    @api.post("/reprocess", status_code=202, tags=["admin"], response_model=JobView,
              responses={**_ADMIN, 200: {"model": JobView, "description": "a dry run: what would be re-processed"},
                         404: {"model": ErrorResponse, "description": "no such run or scenario"}},
              summary="Queue the re-processing of many runs as one job",
              description=("Body: exactly one of `{\"all\": true}` (every run that is stale, failed or without "
                           "results; rejections stand), `{\"scenario_id\": ...}` (the same within a scenario) or "
                           "`{\"run_id\": ...}` (that run whatever its versions), and optionally "
                           "`\"dry_run\": true`. Answers at once: one queue message per run is sent to the "
                           "pipeline's consumers, and `Location` names the job (`GET /jobs/{job_id}`). A dry run "
                           "answers 200 with the runs that would be re-processed and why, and queues nothing."))
    def reprocess_many(body: ReprocessRequest, response: Response, pipeline: PipelineDep, _: WritingAdmin) -> JobView:
        job = pipeline.start_reprocess(run_id=body.run_id, scenario_id=body.scenario_id, all=body.all,
                                       dry_run=body.dry_run)
        if body.dry_run:
            response.status_code = 200
            return JobView(**job)
        response.headers["Location"] = _job_url(job["job_id"])
        return JobView(**job, job_url=_job_url(job["job_id"]))

    @api.get("/jobs/{job_id}", tags=["runs"], response_model=JobView,
             responses={404: {"model": ErrorResponse, "description": "no such job"}},
             summary="A re-processing job's progress: counts and each run's state")
    def get_job(pipeline: PipelineDep, job_id: str) -> JobView:
        return JobView(**pipeline.job(job_id), job_url=_job_url(job_id))

    @api.delete("/runs/{run_id}", status_code=204, tags=["admin"], responses={**_ADMIN, **_NOT_FOUND},
                summary="Delete a run, its raw upload and its results")
    def delete_run(pipeline: PipelineDep, cache: LeaderboardCacheDep, run_id: str, _: WritingAdmin) -> Response:
        pipeline.delete_run(run_id)
        cache.clear()
        return Response(status_code=204)

    @api.get("/compare", tags=["runs"], response_model=Comparison, responses=_NOT_FOUND,
             summary="Two or more runs side by side")
    def compare(pipeline: PipelineDep, runs: str = Query(..., description="comma-separated run ids"),
                distribution: str = Query(DEFAULT_DISTRIBUTION, description="vehicle distribution id")
                ) -> Comparison:
        return views.comparison(pipeline, _run_ids(runs), distribution)

    plots.add_routes(api, _NOT_FOUND)
    exports.add_routes(api, _NOT_FOUND)
    router.include_router(api)  # after /healthz: routes are matched in order
    return router


def _job_url(job_id: str) -> str:
    return f"{API_PREFIX}/jobs/{job_id}"


def _leaderboard_key(scenario_id: str, distribution: str) -> tuple[str, str]:
    return scenario_id, distribution


def fast_leaderboard(pipeline: Pipeline, cache: RenderCache) -> CachedRead:
    """The leaderboard route's cache hits, for :class:`wavebench.web.fastpath.FastReads` to answer."""

    def fingerprint(scenario_id: str) -> object:
        # A remote store must be listed to know its revision: that is the route's job, in a thread.
        return PASS if pipeline.store.remote else views.revision(pipeline, scenario_id)

    return CachedRead(name="leaderboard", prefix=f"{API_PREFIX}/leaderboard/", cache=cache, key=_leaderboard_key,
                      fingerprint=fingerprint, param="distribution", default=DEFAULT_DISTRIBUTION,
                      media_type="application/json")


def _run_ids(text: str) -> list[str]:
    ids = [r.strip() for r in text.split(",") if r.strip()]
    if not ids:
        raise InvalidInput("no run ids given: use ?runs=ID1,ID2")
    if len(ids) > MAX_COMPARED:
        raise InvalidInput(f"at most {MAX_COMPARED} runs can be compared, got {len(ids)}")
    return list(dict.fromkeys(ids))
