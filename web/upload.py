"""Receiving an upload: the request body streamed into the pipeline's spool under a size limit.

Trajectory files of a whole I-210 run are hundreds of megabytes, so the body is never held whole
in memory, and it is written to disk once: its chunks go straight into the upload's spool file
(:meth:`wavebench.pipeline.service.Pipeline.spool`), which is the file the pipeline then stores
(:meth:`~wavebench.pipeline.service.Pipeline.submit_spool`). The spool counts the chunks and
refuses the one that passes the limit (:func:`wavebench.pipeline.spool.check_size`), so a lying or
absent Content-Length does not help; a request whose announced length is already too large is
refused before a byte is read.

The file name is the client's and only ever a label: one longer than ``max_filename_chars`` or
with a control character or a path separator is refused (400). A body without a name is named
``trajectory`` plus the extension its first bytes show (Parquet, gzip CSV/XML, XML, CSV).
"""

from __future__ import annotations

import unicodedata
import zlib
from collections.abc import AsyncIterator
from dataclasses import dataclass, field

from fastapi import Request
from fastapi.concurrency import run_in_threadpool
from starlette.datastructures import Headers, UploadFile
from starlette.formparsers import MultiPartException, MultiPartParser

from wavebench.core.errors import InvalidInput, Problem
from wavebench.pipeline.service import Pipeline
from wavebench.pipeline.spool import Spool, check_size

#: Bytes a multipart body may carry on top of the file: boundaries, part headers and the
#: metadata fields.
MULTIPART_OVERHEAD = 256 * 1024
#: Bytes looked at to tell a nameless upload's format.
_SNIFF_BYTES = 4096


@dataclass
class Upload:
    """A received upload.

    Attributes:
        spool: the file's bytes, on disk once; close the upload when done (deletes it).
        filename: the name the client gave the file ("" when none).
        fields: the other form fields (multipart) or query parameters (raw body).
    """

    spool: Spool
    filename: str
    fields: dict[str, list[str]] = field(default_factory=dict)

    @property
    def size(self) -> int:
        """[bytes] size of the file."""
        return self.spool.size

    def close(self) -> None:
        self.spool.close()


class _SpoolingParser(MultiPartParser):
    """Starlette's multipart parser with the file part written straight into the upload's spool.

    Starlette gives each file part a spooled temporary file of its own, which would be a second
    copy of the body; here the one file part (``max_files=1``) gets the upload's spool instead,
    before any of its bytes arrive. Starlette still writes it through ``UploadFile.write`` (in its
    thread pool), so the spool's limit is checked chunk by chunk as for a raw body.
    """

    def __init__(self, headers: Headers, stream: AsyncIterator[bytes], spool: Spool, **limits: int) -> None:
        super().__init__(headers, stream, **limits)  # type: ignore[arg-type]
        self._spool = spool

    def on_headers_finished(self) -> None:
        super().on_headers_finished()
        part = self._current_part
        if part.file is not None:  # a file part: Starlette just made it an (empty, in-memory) spool
            part.file.file.close()
            part.file = UploadFile(self._spool, size=0, filename=part.file.filename,  # type: ignore[arg-type]
                                   headers=part.file.headers)


def check_filename(name: str, max_chars: int) -> str:
    """``name`` if it may label an upload.

    Raises:
        InvalidInput: longer than ``max_chars``, or holding a path separator or a control
            character (the problem names the first one).
    """
    problem = None
    if len(name) > max_chars:
        problem = f"the file name is {len(name)} characters long, more than max_filename_chars = {max_chars}"
    else:
        bad = next((c for c in name if c in "/\\" or unicodedata.category(c) in ("Cc", "Cf", "Zl", "Zp")), None)
        if bad is not None:
            what = "a path separator" if bad in "/\\" else "a control character"
            problem = f"the file name holds {what} ({bad!r}, U+{ord(bad):04X}) at position {name.index(bad) + 1}"
    if problem is not None:
        raise InvalidInput(f"invalid file name: {problem}", [Problem(problem, column="filename")])
    return name


def sniffed_name(head: bytes) -> str:
    """A name for a nameless upload from its first bytes: ``trajectory`` plus the format's extension."""
    if head[:4] == b"PAR1":
        return "trajectory.parquet"
    gzipped = head[:2] == b"\x1f\x8b"
    if gzipped:
        try:
            head = zlib.decompressobj(16 + zlib.MAX_WBITS).decompress(head, _SNIFF_BYTES)
        except zlib.error:
            head = b""  # damaged: the readers say so, with the file's name
    xml = head.lstrip(b"\xef\xbb\xbf \t\r\n")[:1] == b"<"
    return "trajectory" + (".xml" if xml else ".csv") + (".gz" if gzipped else "")


async def _limited(stream: AsyncIterator[bytes], limit: int, slack: int) -> AsyncIterator[bytes]:
    seen = 0
    async for chunk in stream:
        seen += len(chunk)
        check_size(seen, limit, slack)
        yield chunk


def _check_announced(request: Request, limit: int, slack: int) -> None:
    announced = request.headers.get("content-length")
    if announced and announced.isdigit():
        check_size(int(announced), limit, slack)


async def receive(request: Request, pipeline: Pipeline, max_bytes: int) -> Upload:
    """Stream the request's file into a spool of ``pipeline``.

    A ``multipart/form-data`` body must have exactly one file part (named ``file``) and may have
    metadata fields; any other body is the file itself, with metadata in the query string and
    the file name in the ``filename`` query parameter.

    Args:
        request: the incoming request, body not yet read.
        pipeline: makes the spool (:meth:`wavebench.pipeline.service.Pipeline.spool`).
        max_bytes: [bytes] largest accepted file.

    Raises:
        PayloadTooLarge: the file exceeds ``max_bytes`` (a multipart body: or the whole body
            exceeds it plus :data:`MULTIPART_OVERHEAD`); the spool is deleted.
        InvalidInput: an empty raw body, a malformed multipart body, or one without a file part;
            a file name that ``check_filename`` refuses (a raw body's before it is read).
    """
    multipart = request.headers.get("content-type", "").startswith("multipart/form-data")
    slack = MULTIPART_OVERHEAD if multipart else 0
    max_chars = pipeline.settings.max_filename_chars
    if not multipart:
        for name in request.query_params.getlist("filename"):
            check_filename(name, max_chars)
    _check_announced(request, max_bytes, slack)
    spool = await run_in_threadpool(pipeline.spool, max_bytes)
    try:
        if multipart:
            filename, fields = await _receive_multipart(request, spool, slack)
        else:
            filename, fields = await _receive_raw(request, spool)
        for name in (filename, *fields.get("filename", [])):
            check_filename(name, max_chars)
        if not filename and not any(fields.get("filename", [])):
            filename = sniffed_name(spool.read(_SNIFF_BYTES))
            spool.seek(0)
    except BaseException:
        spool.close()
        raise
    return Upload(spool=spool, filename=filename, fields=fields)


async def _receive_raw(request: Request, spool: Spool) -> tuple[str, dict[str, list[str]]]:
    async for chunk in request.stream():
        spool.write(chunk)
    if spool.size == 0:
        raise InvalidInput("the request body is empty: send the trajectory file as the body")
    spool.seek(0)
    fields: dict[str, list[str]] = {}
    for key, value in request.query_params.multi_items():
        fields.setdefault(key, []).append(value)
    filename = (fields.pop("filename", [""]) or [""])[-1]
    return filename, fields


async def _receive_multipart(request: Request, spool: Spool, slack: int) -> tuple[str, dict[str, list[str]]]:
    parser = _SpoolingParser(request.headers, _limited(request.stream(), spool.limit, slack), spool,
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
        raise InvalidInput("the multipart body has no file part: send the trajectory as the 'file' field")
    spool.seek(0)
    return upload.filename or "", fields
