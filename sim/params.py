"""Parameter dataclasses from ``{"field": value}`` overrides (``--param K=V``, plugin defaults).

Models and controllers keep their parameters in frozen dataclasses with units; this module is the
one place that turns user text into them, so every bad field or value is reported the same way.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any


def params_from_overrides(params_cls: type, overrides: Mapping[str, Any]) -> Any:
    """Build ``params_cls`` from ``{"field": value}``; strings are converted to the field type.

    Raises:
        ValueError: naming an unknown field or a value that does not convert.
    """
    known = {f.name: f for f in dataclasses.fields(params_cls)}
    kwargs = {}
    for key, raw in overrides.items():
        if key not in known:
            raise ValueError(f"{params_cls.__name__} has no parameter {key!r}; known: {', '.join(known)}")
        default = getattr(params_cls(), key)
        try:
            kwargs[key] = type(default)(raw) if isinstance(raw, str) else raw
        except (TypeError, ValueError):
            raise ValueError(f"{params_cls.__name__}.{key}: cannot read {raw!r} as {type(default).__name__}") from None
    return params_cls(**kwargs)
