# wavebench images, built from the locks (hashes checked) with bytecode compiled at install:
#   docker build .                                  the runtime: worker and web app, no dev tools
#   docker build --build-arg WITH_SUMO=1 .          the same with SUMO (the SUMO backend, the study's --engine sumo)
#   docker build --target local-aws .               the runtime plus moto, the local S3/SQS endpoint
#                                                   of docker-compose.yml
FROM python:3.11-slim AS base

ARG WITH_SUMO=0
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    LIBSUMO_AS_TRACI=quiet

WORKDIR /app

# Pinned dependencies first, so code changes do not reinstall them.
COPY requirements/ ./requirements/
RUN pip install --no-cache-dir uv \
 && lock=requirements/runtime.lock \
 && if [ "$WITH_SUMO" = "1" ]; then lock=requirements/runtime-sumo.lock; fi \
 && uv pip install --system --no-cache --compile-bytecode -r "$lock"

COPY pyproject.toml README.md ./
COPY wavebench ./wavebench
COPY core ./core
COPY sim ./sim
COPY energy ./energy
COPY pipeline ./pipeline
COPY sql ./sql
COPY web ./web
RUN uv pip install --system --no-cache --no-deps --compile-bytecode . && rm -rf build *.egg-info

RUN useradd --create-home --uid 1000 wavebench && mkdir -p /data && chown wavebench /data
VOLUME ["/data"]
ENV WAVEBENCH_DATA_DIR=/data

FROM base AS local-aws
RUN uv pip install --system --no-cache --compile-bytecode -r requirements/local-aws.lock
USER wavebench
CMD ["moto_server", "-H", "0.0.0.0", "-p", "5000"]

FROM base AS runtime
USER wavebench
CMD ["wavebench", "--help"]
