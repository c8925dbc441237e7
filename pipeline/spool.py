"""One upload's bytes on disk, counted against the upload limit as they arrive.

An upload is written once, to a temporary file in ``<data_dir>/spool``, by whoever receives it:
the web layer (:mod:`wavebench.web.upload`) straight from the request body, or
:meth:`wavebench.pipeline.service.Pipeline.submit` from a stream. The pipeline then stores that
very file (:meth:`~wavebench.pipeline.service.Pipeline.submit_spool`); nothing copies the body a
second time. The size limit is checked here, by :func:`check_size`, as each chunk is written: a
lying or absent Content-Length does not help, and an over-long upload never reaches the store.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from types import TracebackType
from typing import BinaryIO

from wavebench.core.errors import PayloadTooLarge

#: [bytes] read size when spooling a stream.
CHUNK = 1 << 20


def too_large(limit: int) -> PayloadTooLarge:
    """The error of an upload over ``limit`` bytes."""
    return PayloadTooLarge(f"the upload is larger than the limit of {limit} bytes ({limit / 2**20:.1f} MiB)")


def check_size(size: int, limit: int, slack: int = 0) -> None:
    """Refuse ``size`` bytes when they exceed ``limit``: the one check of the upload limit.

    Args:
        size: [bytes] bytes seen so far (or announced).
        limit: [bytes] largest accepted file.
        slack: [bytes] what a body may carry on top of the file (a multipart envelope); the
            error still names ``limit``.

    Raises:
        PayloadTooLarge: ``size > limit + slack``.
    """
    if size > limit + slack:
        raise too_large(limit)


class Spool:
    """A temporary file that refuses to grow past a limit; deleted when closed.

    Args:
        directory: where the file is made (created if missing).
        limit: [bytes] largest accepted content.

    Attributes:
        path: the file, for :meth:`wavebench.pipeline.store.ObjectStore.put_file`.
        size: [bytes] bytes written so far.
    """

    def __init__(self, directory: Path, limit: int) -> None:
        directory.mkdir(parents=True, exist_ok=True)
        self._file = tempfile.NamedTemporaryFile(dir=directory, prefix="upload-", delete=True)  # noqa: SIM115
        self.path = Path(self._file.name)
        self.limit = limit
        self.size = 0

    def write(self, data: bytes) -> int:
        """Append ``data``; raises PayloadTooLarge (writing nothing) when it would pass the limit."""
        check_size(self.size + len(data), self.limit)
        self.size += len(data)
        return self._file.write(data)

    def fill(self, fileobj: BinaryIO) -> int:
        """Copy a readable binary stream to its end; returns the size [bytes]."""
        while chunk := fileobj.read(CHUNK):
            self.write(chunk)
        return self.size

    def flush(self) -> None:
        """Hand what was written to the file, so ``path`` reads it whole."""
        self._file.flush()

    def seek(self, offset: int, whence: int = 0) -> int:
        return self._file.seek(offset, whence)

    def read(self, size: int = -1) -> bytes:
        return self._file.read(size)

    @property
    def closed(self) -> bool:
        return self._file.closed

    def close(self) -> None:
        """Delete the file (idempotent)."""
        self._file.close()

    def __enter__(self) -> Spool:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
