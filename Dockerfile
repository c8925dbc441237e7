# wavebench: one image for the worker, the web app and the local S3/SQS endpoint (moto server).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    LIBSUMO_AS_TRACI=quiet

WORKDIR /app

# Pinned dependencies first, so code changes do not reinstall them.
COPY requirements.lock ./
RUN pip install --no-cache-dir uv \
 && uv pip install --system --no-cache -r requirements.lock

COPY pyproject.toml README.md ./
COPY wavebench ./wavebench
COPY core ./core
COPY sim ./sim
COPY energy ./energy
COPY pipeline ./pipeline
COPY sql ./sql
COPY web ./web
RUN uv pip install --system --no-cache --no-deps -e .

RUN useradd --create-home --uid 1000 wavebench && mkdir -p /data && chown wavebench /data
USER wavebench
VOLUME ["/data"]
ENV WAVEBENCH_DATA_DIR=/data

CMD ["wavebench", "--help"]
