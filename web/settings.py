"""Settings of the web service: the pipeline's settings plus what only the server needs.

The app builds its pipeline from the same object, so one set of ``WAVEBENCH_*`` environment
variables configures both, and a bad value fails at start-up, not on the first request.
"""

from __future__ import annotations

from pydantic import Field

from wavebench.pipeline.settings import PipelineSettings


class WebSettings(PipelineSettings):
    """Pipeline settings plus the web server's own (environment prefix ``WAVEBENCH_``).

    Attributes:
        run_consumer: process the queue in this process (start/stop with the app's lifespan).
        cors_origins: origins allowed to call the JSON API from a browser (none by default).
        fast_reads: answer fresh cache hits of the leaderboard JSON and page before FastAPI
            routes them (:mod:`wavebench.web.fastpath`); off, every request goes through the routes, with
            the same answers, only slower.
        write_limit_per_minute_token, write_limit_per_minute_address: writes (uploads and admin
            actions) a token, and a client address, may make per minute (:mod:`wavebench.web.ratelimit`;
            0: no limit).
        uploads_at_once: received uploads checked and stored at the same time; more wait their
            turn (receiving the body takes none: a slow client holds no turn). The provenance
            check and the store write of an upload run on threads that take the interpreter in
            turns with the event loop, so fifty at once made every read wait behind fifty threads.
        render_wait_s: [s] in a burst of changes, longest the reader that starts a leaderboard's
            re-render waits for it before it is given the body the render replaces
            (:mod:`wavebench.web.cache`); the render goes on and is served once done. Outside a
            burst, and for a first render, the reader waits for the render.
    """

    run_consumer: bool = True
    cors_origins: list[str] = Field(default_factory=list)
    fast_reads: bool = True
    write_limit_per_minute_token: int = Field(default=120, ge=0)
    write_limit_per_minute_address: int = Field(default=600, ge=0)
    uploads_at_once: int = Field(default=4, ge=1, le=1024)
    render_wait_s: float = Field(default=0.05, ge=0.0, le=60.0)
