"""Receiving an upload: the request body streamed to a spooled file under a size limit.

Trajectory files of a whole I-210 run are hundreds of megabytes, so the body is never held whole
in memory: chunks are counted as they arrive and written to a temporary file that moves to disk
past 1 MiB. The limit is enforced while streaming (a lying or absent Content-Length does not
help), and the request is refused early when the announced length is already too large.
"""

from __future__ import annotations

import tempfile
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import IO

from fastapi import Request
from starlette.datastructures import UploadFile
from starlette.formparsers import MultiPartException, MultiPartParser

from wavebench.core.errors import InvalidInput, PayloadTooLarge

#: Bytes a multipart body may carry on top of the file: boundaries, part headers and the
#: metadata fields.
MULTIPART_OVERHEAD = 256 * 1024

#: Size above which a spooled upload moves from memory to a temporary file [bytes].
SPOOL_BYTES = 1024 * 1024


@dataclass
class Upload:
    """A received upload.

    Attributes:
        file: the file's bytes, positioned at the start; close it when done.
        filename: the name the client gave the file ("" when none).
        fields: the other form fields (multipart) or query parameters (raw body).
        size: [bytes] size of the file.
    """

    file: IO[bytes]
    filename: str
    size: int
    fields: dict[str, list[str]] = field(default_factory=dict)

    def close(self) -> None:
        self.file.close()


def _too_large(limit: int) -> PayloadTooLarge:
    return PayloadTooLarge(f"the upload is larger than the limit of {limit} bytes ({limit / 2**20:.1f} MiB)")


async def _limited(stream: AsyncIterator[bytes], limit: int, file_limit: int) -> AsyncIterator[bytes]:
    seen = 0
    async for chunk in stream:
        seen += len(chunk)
        if seen > limit:
            raise _too_large(file_limit)
        yield chunk


def _check_announced(request: Request, limit: int, file_limit: int) -> None:
    announced = request.headers.get("content-length")
    if announced and announced.isdigit() and int(announced) > limit:
        raise _too_large(file_limit)


async def receive(request: Request, max_bytes: int) -> Upload:
    """Stream the request's file to a spooled temporary file.

    A ``multipart/form-data`` body must have exactly one file part (named ``file``) and may have
    metadata fields; any other body is the file itself, with metadata in the query string and
    the file name in the ``filename`` query parameter.

    Args:
        request: the incoming request, body not yet read.
        max_bytes: [bytes] largest accepted file.

    Raises:
        PayloadTooLarge: the body exceeds ``max_bytes`` (plus multipart overhead).
        InvalidInput: a malformed multipart body, or one without a file part.
    """
    content_type = request.headers.get("content-type", "")
    if content_type.startswith("multipart/form-data"):
        return await _receive_multipart(request, max_bytes)
    return await _receive_raw(request, max_bytes)


async def _receive_raw(request: Request, max_bytes: int) -> Upload:
    _check_announced(request, max_bytes, max_bytes)
    spool = tempfile.SpooledTemporaryFile(max_size=SPOOL_BYTES)  # noqa: SIM115 (the Upload owns it)
    size = 0
    try:
        async for chunk in _limited(request.stream(), max_bytes, max_bytes):
            spool.write(chunk)
            size += len(chunk)
    except BaseException:
        spool.close()
        raise
    if size == 0:
        spool.close()
        raise InvalidInput("the request body is empty: send the trajectory file as the body")
    spool.seek(0)
    fields: dict[str, list[str]] = {}
    for key, value in request.query_params.multi_items():
        fields.setdefault(key, []).append(value)
    filename = (fields.pop("filename", [""]) or [""])[-1]
    return Upload(file=spool, filename=filename, size=size, fields=fields)


async def _receive_multipart(request: Request, max_bytes: int) -> Upload:
    limit = max_bytes + MULTIPART_OVERHEAD
    _check_announced(request, limit, max_bytes)
    parser = MultiPartParser(request.headers, _limited(request.stream(), limit, max_bytes),
                             max_files=1, max_fields=100, max_part_size=64 * 1024)
    try:
        form = await parser.parse()
    except MultiPartException as exc:
        raise InvalidInput(f"malformed multipart body: {exc.message}") from None
    fields: dict[str, list[str]] = {}
    upload: UploadFile | None = None
    for key, value in form.multi_items():
        if isinstance(value, UploadFile):
            upload = value
        else:
            fields.setdefault(key, []).append(value)
    if upload is None:
        await form.close()
        raise InvalidInput("the multipart body has no file part: send the trajectory as the 'file' field")
    size = upload.size if upload.size is not None else 0
    if size > max_bytes:
        await form.close()
        raise _too_large(max_bytes)
    upload.file.seek(0)
    return Upload(file=upload.file, filename=upload.filename or "", size=size, fields=fields)
