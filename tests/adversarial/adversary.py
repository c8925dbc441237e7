"""What the adversarial tests share besides fixtures: the service handle, the store's contents, uploads."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import httpx
from corpus import SCENARIO

from wavebench.pipeline.service import Pipeline
from wavebench.web.paths import API_PREFIX


@dataclass
class Service:
    url: str
    token: str
    admin_token: str
    pipeline: Pipeline
    data_dir: Path


def stored(service: Service) -> set[str]:
    """Every object in the store (keys, objects being written included) and every upload spool file."""
    root = service.pipeline.store.root
    objects = {p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()}
    spool = service.data_dir / "spool"
    return objects | {"spool:" + p.name for p in spool.rglob("*") if p.is_file()}


def run_objects(service: Service, run_id: str) -> list[str]:
    """Keys of everything stored for one run, by kind: raw, status, results."""
    return sorted(k for k in stored(service) if f"run={run_id}" in k)


def upload(client: httpx.Client, name: str, body: bytes, **fields: str) -> httpx.Response:
    data = {"scenario_id": SCENARIO, "controller": "idm", **fields}
    return client.post(f"{API_PREFIX}/runs", files={"file": (name, body, "application/octet-stream")}, data=data)
