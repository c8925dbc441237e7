"""Turning an upload's form fields (or query parameters) into the run's metadata.

The submitter is always the token's holder, never a field, so nobody can submit in someone
else's name; a run declared as a baseline needs an admin token because it changes every other
run's mpg change and fuel saved.
"""

from __future__ import annotations

import json

from pydantic import ValidationError

from wavebench.core.errors import Forbidden, InvalidInput, Problem
from wavebench.pipeline.provenance import resolve
from wavebench.pipeline.records import RunMetadata
from wavebench.web.auth import Principal
from wavebench.web.errors import invalid_from_validation

#: Fields a submission may carry; anything else is refused so typos do not pass silently.
FIELDS = ("scenario_id", "scenario", "controller", "params", "param", "penetration", "engine",
          "engine_version", "seed", "is_baseline", "format", "notes", "filename")

_TRUE = {"1", "true", "yes", "on"}
_FALSE = {"0", "false", "no", "off", ""}


def parse_param_value(text: str) -> float | str:
    """A parameter value: a number when it reads as one, otherwise the text."""
    try:
        return float(text)
    except ValueError:
        return text


def params_from_fields(fields: dict[str, list[str]]) -> dict[str, float | str]:
    """Controller parameters from a ``params`` JSON object and/or repeated ``param=K=V`` fields."""
    params: dict[str, float | str] = {}
    for text in fields.get("params", []):
        if not text.strip():
            continue
        try:
            value = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InvalidInput("params must be a JSON object", [Problem(f"not JSON: {exc.msg}", column="params")]) from None
        if not isinstance(value, dict):
            raise InvalidInput("params must be a JSON object", [Problem("not an object", column="params")])
        params.update(value)
    for item in fields.get("param", []):
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise InvalidInput(f"param {item!r} must look like K=V", [Problem("expected K=V", column="param")])
        params[key.strip()] = parse_param_value(value.strip())
    return params


def _flag(text: str) -> bool:
    low = text.strip().lower()
    if low in _TRUE:
        return True
    if low in _FALSE:
        return False
    raise InvalidInput(f"is_baseline must be true or false, got {text!r}", [Problem("not a boolean", column="is_baseline")])


def metadata_from_fields(fields: dict[str, list[str]], filename: str, principal: Principal,
                         record: dict | None = None) -> RunMetadata:
    """Validated metadata of an upload.

    Args:
        fields: form fields or query parameters, each with all its values.
        filename: the uploaded file's name (may be empty for a raw body without ``filename``).
        principal: the token's holder, recorded as submitter.
        record: the file's provenance record (:func:`wavebench.pipeline.provenance.read_record`);
            fields it carries may be left out, and a field that contradicts it is refused.

    Raises:
        InvalidInput: an unknown or invalid field (the problem names it as ``column``), or a
            declared value that contradicts the file.
        Forbidden: ``is_baseline`` from a token that is not an admin's.
    """
    unknown = sorted(set(fields) - set(FIELDS))
    if unknown:
        raise InvalidInput(f"unknown metadata field(s): {', '.join(unknown)}",
                           [Problem("unknown field", column=name) for name in unknown])
    last = {k: v[-1] for k, v in fields.items() if v}
    given: dict[str, object] = {k: last[k] for k in ("controller", "engine", "engine_version", "format", "notes")
                                if k in last and last[k].strip()}
    scenario = last.get("scenario_id", last.get("scenario", "")).strip()
    if scenario:
        given["scenario_id"] = scenario
    params = params_from_fields(fields)
    if params:
        given["params"] = params
    for name in ("penetration", "seed"):
        if last.get(name, "").strip():
            given[name] = _number(name, last[name])
    given["is_baseline"] = _flag(last.get("is_baseline", ""))
    name = last.get("filename") or filename
    if name:
        given["filename"] = name
    given["submitter"] = principal.name
    if given["is_baseline"] and not principal.admin:
        raise Forbidden(f"token {principal.name!r} may submit runs but only an admin token may submit a baseline")
    resolved = resolve(given, record, str(given.get("filename") or "the upload"))
    try:
        return RunMetadata(**resolved)
    except ValidationError as exc:
        raise invalid_from_validation(exc, "run metadata") from None


def _number(name: str, text: str) -> float | int:
    try:
        value = float(text)
    except ValueError:
        raise InvalidInput(f"{name} must be a number, got {text!r}", [Problem("not a number", column=name)]) from None
    return int(value) if name == "seed" and value.is_integer() else value
