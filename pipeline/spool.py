"""One upload's bytes on disk, counted against the upload limit as they arrive.

An upload is written once, to a temporary file in ``<data_dir>/spool``, by whoever receives it:
the web layer (:mod:`wavebench.web.upload`) straight from the request body, or
:meth:`wavebench.pipeline.service.Pipeline.submit` from a stream. The pipeline then stores that
very file (:meth:`~wavebench.pipeline.service.Pipeline.submit_spool`); nothing copies the body a
second time. The size limit is checked here, by :func:`check_size`, as each chunk is written: a
lying or absent Content-Length does not help, and an over-long upload never reaches the store.

While an upload is being stored its run has an entry in ``<data_dir>/pending``
(:class:`Pending`), locked by the process storing it. An entry whose lock anyone can take is an
upload that never finished: its process was killed, or it failed and could not undo what it had
written (the store went away). :meth:`wavebench.pipeline.service.Pipeline.recover_uploads` finishes
or undoes those.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import BinaryIO

from wavebench.core.errors import PayloadTooLarge

#: [bytes] read size when spooling a stream.
CHUNK = 1 << 20


def too_large(limit: int) -> PayloadTooLarge:
    """The error of an upload over ``limit`` bytes."""
    return PayloadTooLarge(f"the upload is larger than the limit of {limit} bytes ({limit / 2**20:.1f} MiB, "
                           "the setting max_upload_bytes)")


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


class PendingUpload:
    """One upload being stored: its entry file, locked (``flock``) while this object holds it.

    Attributes:
        path: the entry file.
        doc: what it records: ``run_id``, ``scenario_id``, ``metadata_key``, ``trajectory_key``,
            ``step`` (the last write started: ``metadata``, ``status``, ``trajectory``) and
            ``state`` (``storing``, or ``failed`` once the upload was refused).
    """

    def __init__(self, path: Path, fd: int, doc: dict) -> None:
        self.path, self._fd, self.doc = path, fd, doc

    def note(self, **fields) -> None:
        """Record a step (``step=...``) or the outcome (``state="failed"``), durably."""
        self.doc.update(fields)
        data = json.dumps(self.doc).encode()
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, data, 0)
        os.fsync(self._fd)

    def finish(self) -> None:
        """The upload was stored and answered, or undone: drop the entry."""
        self.path.unlink(missing_ok=True)
        self.release()

    def release(self) -> None:
        """Keep the entry but let go of it (for :meth:`Pending.abandoned` to find)."""
        if self._fd >= 0:
            os.close(self._fd)  # closing drops the lock
            self._fd = -1


class Pending:
    """The entries of uploads in flight, in one directory shared by every process of a data directory.

    Args:
        directory: where the entries are (created if missing).
    """

    def __init__(self, directory: Path) -> None:
        directory.mkdir(parents=True, exist_ok=True)
        self.directory = directory

    def begin(self, **doc) -> PendingUpload:
        """A new, locked entry recording ``doc`` (and ``state`` ``storing``)."""
        # Locked and written before it gets its name, so nobody sees it unlocked or half written.
        fd, tmp = tempfile.mkstemp(dir=self.directory, prefix=".new-", suffix=".tmp")
        fcntl.flock(fd, fcntl.LOCK_EX)
        path = self.directory / f"{doc['run_id']}.json"
        entry = PendingUpload(path, fd, {**doc, "state": "storing", "started": time.time()})
        entry.note()
        os.replace(tmp, path)
        return entry

    def abandoned(self) -> Iterator[PendingUpload]:
        """Entries no process holds, each locked for the caller while it is looked at (release
        or finish it)."""
        for path in sorted(self.directory.glob("*.json")):
            try:
                fd = os.open(path, os.O_RDWR)
            except FileNotFoundError:
                continue  # finished meanwhile
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)  # its upload is being stored right now
                continue
            if not path.exists():  # finished between our open and our lock
                os.close(fd)
                continue
            try:
                doc = json.loads(os.pread(fd, 1 << 16, 0) or b"{}")
            except ValueError:
                doc = {}
            if "run_id" not in doc:  # not an entry of ours
                with contextlib.suppress(OSError):
                    path.unlink()
                os.close(fd)
                continue
            yield PendingUpload(path, fd, doc)
