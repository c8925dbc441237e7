"""Pipeline settings, read from ``WAVEBENCH_*`` environment variables and validated at start-up."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Literal

from pydantic import Field, ValidationError, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from wavebench.core.errors import InvalidInput

#: [bytes] default of ``max_line_bytes``: a trajectory row is ~100 bytes and a provenance line at
#: most 64 KiB, so 1 MiB is far beyond any real line and small next to the 8 MiB CSV read block.
MAX_LINE_BYTES = 1 << 20
#: [bytes] default of ``max_decompressed_bytes``: 8 × the default ``max_upload_bytes`` (2 GiB).
#: Trajectory CSV compresses about 4-6× with gzip, so a legitimate upload at the size limit fits;
#: a gzip bomb (up to ~1000×) is stopped after reading at most this much.
MAX_DECOMPRESSED_BYTES = 16 * 1024**3
#: Default of ``max_filename_chars``: the common file-system limit for one name.
MAX_FILENAME_CHARS = 255
#: Default of ``max_columns``: the contract has 22 columns and SUMO's FCD output with every
#: optional attribute about 40, so 256 leaves room for any simulator's extra columns, while a
#: header of a hundred thousand columns (a DoS on the parser and on the error report) is refused.
MAX_COLUMNS = 256
#: Default of ``max_rows``: the I-210 scenario writes about 5 M rows (one per vehicle per step);
#: 50 M is ten of those, a long run with a fine step, and bounds the time one file can take.
MAX_ROWS = 50_000_000
#: Default of ``max_vehicles``: an I-210 run has a few thousand vehicles; 1 M distinct ids is far
#: beyond any real scenario and bounds the per-vehicle state (about 100 bytes a vehicle).
MAX_VEHICLES = 1_000_000
#: Default of ``max_xml_depth``: SUMO's FCD XML nests three deep (``fcd-export`` > ``timestep`` >
#: ``vehicle``); 16 leaves room for wrappers and is nowhere near a nesting bomb.
MAX_XML_DEPTH = 16
#: Default of ``max_time_steps``: a day at SUMO's finest common step (0.1 s) is 864 000 steps.
#: Empty ``<timestep/>`` elements cost parse time without adding rows (about 3 µs each), so
#: this bounds an FCD file of nothing but steps to a few seconds.
MAX_TIME_STEPS = 1_000_000
#: Default of ``max_run_s``: the largest file the other limits admit (50 M rows) is validated,
#: converted and scored in about 70 s on two cores; ten minutes leaves a loaded machine room.
MAX_RUN_S = 600.0

# S3's bucket naming rules, minus the rarely used dotted form.
_BUCKET = re.compile(r"^[a-z0-9][a-z0-9-]{1,61}[a-z0-9]$")


class PipelineSettings(BaseSettings):
    """Where runs are stored and queued, and how hard the consumer tries.

    Attributes:
        data_dir: directory of the embedded store, queue and catalog (the catalog is kept here in
            S3 mode too, as a cache of the bucket).
        store: ``"local"`` (embedded directory store + SQLite queue) or ``"s3"`` (S3 + SQS).
        bucket: bucket name; in local mode the name written into the S3-shaped events.
        s3_endpoint_url: S3/SQS endpoint (a moto server locally); None for AWS.
        queue_url: SQS queue URL fed by the bucket's notification (s3 mode only).
        region: AWS region.
        max_upload_bytes: [bytes] largest accepted upload.
        max_line_bytes: [bytes] longest line of a CSV trajectory (and longest stretch of an XML
            one without a complete element); a longer one rejects the run. It bounds the memory
            one line can take and keeps the reader's buffering linear.
        max_decompressed_bytes: [bytes] most bytes a trajectory may hold once decompressed
            (gzip CSV/XML; plain files count their own size); more rejects the run. Default
            ``MAX_DECOMPRESSED_BYTES``: 8 × the default upload limit, room for any real gzip CSV
            at that limit, while a gzip bomb stops there instead of running for hours.
        max_filename_chars: longest file name an upload may give; a longer one is refused.
        max_columns: [columns] most columns a CSV header or Parquet schema (or attributes of a
            SUMO XML ``<vehicle>``) may have; more rejects the run before any row is read.
            Default ``MAX_COLUMNS``.
        max_rows: [rows] most data rows a trajectory may have (``<vehicle>`` records for SUMO
            XML); reading stops at the first row past it and rejects the run. Default
            ``MAX_ROWS``.
        max_vehicles: [vehicles] most distinct vehicle ids a trajectory may have; reading stops
            at the chunk that passes it and rejects the run. Default ``MAX_VEHICLES``.
        max_time_steps: [steps] most ``<timestep>`` elements (empty ones included) and other
            elements that are not vehicle records a SUMO FCD XML file may have; the other formats'
            time steps are rows, bounded by ``max_rows``. Default ``MAX_TIME_STEPS``.
        max_xml_depth: [elements] deepest nesting of elements in a SUMO FCD XML file; a deeper
            element rejects the run. Default ``MAX_XML_DEPTH``. (A DOCTYPE or entity declaration
            is always refused: SUMO never writes one.)
        max_run_s: [s] longest one run's validation, conversion and KPIs may take (0: no limit);
            a run past it is stopped where it is, rejected with a reason that names the limit, and
            nothing of it is stored, so no file holds a consumer for longer. Default ``MAX_RUN_S``.
        max_receives: a message received this many times without success goes to the dead-letter
            queue (SQS: the queue's RedrivePolicy maxReceiveCount).
        visibility_timeout_s: [s] how long a received message stays hidden; a worker killed
            mid-run leaves it to reappear after this.
        retry_delay_s: [s] delay before a failed message is offered again.
        wait_time_s: [s] long-polling wait of one receive (SQS allows at most 20).
        poll_interval_s: [s] how often waits re-check state written by other processes.
        worker_threads: receive loops of one worker process.
        receive_batch: messages one receive loop takes at once (1 to 10). With 1, the default,
            a slow run holds up only the loop handling it: a loop handles its batch in order, so
            with more each run would also wait for the ones received before it.
        server_consumers: consumer processes ``wavebench serve`` starts beside the server (each
            handles one run at a time): with two, one slow or hostile run never holds up the
            others, and on an idle machine two runs are processed side by side.
        reproduce: re-simulate every done run whose provenance allows it and compare its KPIs
            (:mod:`wavebench.pipeline.reproduce`); on by default.
        lease_s: [s] a consumer holds the messages it received for this long and extends the
            hold every third of it while it handles them, so the messages of a consumer that
            crashed come back to the queue within ``lease_s`` (or ``visibility_timeout_s`` when
            that is shorter; it stays the queue's own default, for receivers that do not extend).
        max_backoff_s: [s] longest pause between a failed message's attempts (the pause doubles
            from ``retry_delay_s``), and between the consumer's attempts to reach an unreachable
            store or queue: how long recovery can lag once the endpoint is back.
        catalog_write_timeout_s: [s] how long a write to the catalog waits for another process's
            write lock before it is refused with a 503 (reads never wait on it).
        reproduce_delay_s: [s] on SQS, which has no priorities, the delay the pipeline's own
            jobs are sent with so that fresh uploads go first (the local queue uses a priority).
        energy_models: directory of extra energy-model family files (``WAVEBENCH_ENERGY_MODELS``),
            read when the process starts (``wavebench.energy.families``); every process that
            computes or serves results must see the same one.
        store_trajectories: keep each run's per-sample result (its trajectory with the energy
            columns, the ``trajectories`` table, as large as the upload) in the store, as Athena's
            ``trajectories`` table needs (the SAM template turns it on). Off, the default, a run
            stores its KPI tables only and ``trajectories`` is derived from the raw upload when
            it is downloaded (about a run's processing time).
        hold_fifo: test hook: after claiming a run the handler blocks reading this FIFO until its
            writer closes it, so a test can kill a worker mid-run deterministically.
    """

    model_config = SettingsConfigDict(env_prefix="WAVEBENCH_", extra="ignore")

    data_dir: Path = Path("wavebench-data")
    store: Literal["local", "s3"] = "local"
    bucket: str = "wavebench"
    s3_endpoint_url: str | None = None
    queue_url: str | None = None
    region: str = "us-east-1"
    max_upload_bytes: int = Field(default=2 * 1024**3, gt=0)
    max_line_bytes: int = Field(default=MAX_LINE_BYTES, ge=1024)
    max_decompressed_bytes: int = Field(default=MAX_DECOMPRESSED_BYTES, gt=0)
    max_filename_chars: int = Field(default=MAX_FILENAME_CHARS, ge=16, le=4096)
    max_columns: int = Field(default=MAX_COLUMNS, ge=4)
    max_rows: int = Field(default=MAX_ROWS, ge=1)
    max_vehicles: int = Field(default=MAX_VEHICLES, ge=1)
    max_xml_depth: int = Field(default=MAX_XML_DEPTH, ge=3, le=1000)
    max_time_steps: int = Field(default=MAX_TIME_STEPS, ge=2)
    max_run_s: float = Field(default=MAX_RUN_S, ge=0, le=86400)
    max_receives: int = Field(default=5, ge=1, le=1000)
    visibility_timeout_s: int = Field(default=300, ge=1, le=43200)
    retry_delay_s: int = Field(default=2, ge=0, le=43200)
    wait_time_s: int = Field(default=5, ge=0, le=20)
    poll_interval_s: float = Field(default=0.25, gt=0, le=60)
    worker_threads: int = Field(default=1, ge=1, le=64)
    receive_batch: int = Field(default=1, ge=1, le=10)
    server_consumers: int = Field(default=2, ge=1, le=64)
    reproduce: bool = True
    lease_s: int = Field(default=30, ge=3, le=43200)
    max_backoff_s: float = Field(default=30.0, gt=0, le=900)
    catalog_write_timeout_s: float = Field(default=10.0, gt=0, le=600)
    reproduce_delay_s: int = Field(default=60, ge=0, le=900)
    store_trajectories: bool = False
    hold_fifo: Path | None = None
    energy_models: Path | None = None

    @model_validator(mode="after")
    def _consistent(self) -> PipelineSettings:
        if not _BUCKET.match(self.bucket):
            raise ValueError(f"bucket {self.bucket!r} is not a valid S3 bucket name (3-63 of a-z, 0-9, '-')")
        if self.store == "s3" and not self.queue_url:
            raise ValueError("store 's3' needs queue_url (WAVEBENCH_QUEUE_URL): the SQS queue the bucket notifies")
        if self.s3_endpoint_url and not self.s3_endpoint_url.startswith(("http://", "https://")):
            raise ValueError(f"s3_endpoint_url {self.s3_endpoint_url!r} must start with http:// or https://")
        return self


def load_settings(**overrides) -> PipelineSettings:
    """Settings from the environment with explicit overrides (None values are ignored).

    Raises:
        InvalidInput: a setting is invalid; the message names each bad setting and its variable.
    """
    given = {k: v for k, v in overrides.items() if v is not None}
    try:
        return PipelineSettings(**given)
    except ValidationError as exc:
        lines = []
        for err in exc.errors():
            field = ".".join(str(p) for p in err["loc"]) or "settings"
            var = f" (WAVEBENCH_{field.upper()})" if err["loc"] else ""
            lines.append(f"{field}{var}: {err['msg']}")
        raise InvalidInput("invalid pipeline settings: " + "; ".join(lines)) from None
