"""The AWS Lambda entry point (``Handler`` in ``infra/template.yaml``).

Lambda calls ``handler(event, context)``; this module wires the handler's parts from the
``WAVEBENCH_*`` environment once per container (the first event pays for it, later ones reuse
the clients) and hands every event to :func:`wavebench.pipeline.handlers.handler`, the same
function the embedded consumer and ``wavebench worker`` call.
"""

from __future__ import annotations

import os
from functools import cache
from typing import Any

from wavebench.pipeline import handlers
from wavebench.pipeline.deps import Deps
from wavebench.pipeline.factories import build_deps
from wavebench.pipeline.settings import load_settings

#: The only writable place on Lambda.
LAMBDA_DATA_DIR = "/tmp/wavebench"


@cache
def deps_from_env() -> Deps:
    """Handler parts from ``WAVEBENCH_*`` variables; on Lambda the data directory defaults to /tmp."""
    overrides = {}
    if "AWS_LAMBDA_FUNCTION_NAME" in os.environ and "WAVEBENCH_DATA_DIR" not in os.environ:
        overrides["data_dir"] = LAMBDA_DATA_DIR
    return build_deps(load_settings(**overrides))


def handler(event: dict, context: Any) -> dict:
    """Process one Lambda event (S3 notification or SQS batch); see :func:`handlers.handler`."""
    return handlers.handler(event, context, deps_from_env())
