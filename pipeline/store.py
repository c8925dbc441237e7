"""Object stores with S3's data model: a local directory (embedded default) or an S3 bucket.

Both expose the same small interface. The local store writes each object atomically (temp file
+ rename) and emits the ObjectCreated event S3 would send for keys under its notification prefix,
so the embedded default drives the same handler as S3 → SQS.
"""

from __future__ import annotations

import errno
import hashlib
import io
import os
import shutil
import tempfile
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import pyarrow as pa
import pyarrow.parquet as pq

from wavebench.core.errors import NotFound, Unavailable
from wavebench.pipeline import events

_CHUNK = 1 << 20  # [bytes]

#: [s] when a client refused with :class:`StoreUnavailable` is told to try again (``Retry-After``).
RETRY_AFTER_S = 5.0

#: botocore's errors of an endpoint that cannot be reached or stopped answering.
_UNREACHABLE = {"EndpointConnectionError", "ConnectionClosedError", "ConnectTimeoutError", "ReadTimeoutError",
                "HTTPClientError", "ProxyConnectionError"}


class StoreUnavailable(Unavailable):
    """The object store or the queue cannot be reached, or cannot take a write now (HTTP 503).

    Not the client's fault and not lasting: ``retry_after_s`` [s] says when to try again.
    """

    def __init__(self, message: str, retry_after_s: float = RETRY_AFTER_S) -> None:
        super().__init__(message, retry_after_s)


def unreachable(exc: BaseException) -> bool:
    """Whether ``exc`` says an endpoint (store, queue) is unreachable or cannot take a write now:
    a refused, reset or timed-out connection (botocore's or the socket's), or a full disk."""
    if isinstance(exc, StoreUnavailable | ConnectionError | TimeoutError):
        return True
    if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return True
    return any(c.__module__.startswith("botocore") and c.__name__ in _UNREACHABLE for c in type(exc).__mro__)


@dataclass(frozen=True)
class ObjectInfo:
    """One stored object: key, size [bytes], ETag (None where listing does not give one) and
    last-modified time [s since the epoch] (None when unknown)."""

    key: str
    size: int
    etag: str | None = None
    modified: float | None = None


class ObjectStore(Protocol):
    """What the pipeline needs of a bucket: :class:`LocalStore` and :class:`S3Store` both provide it."""

    bucket: str
    remote: bool

    def put_bytes(self, key: str, data: bytes) -> ObjectInfo: ...
    def put_file(self, key: str, path: Path) -> ObjectInfo: ...
    def get_bytes(self, key: str) -> bytes: ...
    def download(self, key: str, dest: Path) -> None: ...
    def head(self, key: str) -> ObjectInfo | None: ...
    def exists(self, key: str) -> bool: ...
    def list(self, prefix: str) -> Iterator[ObjectInfo]: ...
    def list_prefixes(self, prefix: str) -> list[str]: ...
    def delete(self, key: str) -> None: ...
    def delete_prefix(self, prefix: str) -> int: ...
    def read_parquet(self, key: str) -> pa.Table: ...
    def write_parquet(self, key: str, table: pa.Table) -> ObjectInfo: ...


class LocalStore:
    """A bucket as a directory: ``<root>/<key>``, keys with ``/`` mapped to subdirectories.

    Args:
        root: directory holding the objects.
        bucket: bucket name written into events.
        notify: called with each ObjectCreated event (S3 JSON) for keys under ``notify_prefix``.
        notify_prefix: key prefix the notification is configured for (the bucket's ``raw/``).
        region: region written into events.
    """

    remote = False

    #: Keys flushed to disk before their write returns: uploads and run state cannot be
    #: recomputed; results can (``wavebench reprocess``), so they skip the cost of an fsync.
    durable_prefixes: tuple[str, ...] = ("raw/", "status/", "baselines/")

    def __init__(self, root: Path, bucket: str, *, notify: Callable[[dict], None] | None = None,
                 notify_prefix: str = "raw/", region: str = "us-east-1") -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.bucket = bucket
        self._notify = notify
        self._notify_prefix = notify_prefix
        self._region = region
        self._seq = 0
        self._lock = threading.Lock()

    def _path(self, key: str) -> Path:
        parts = key.split("/")
        if not key or key.startswith("/") or any(p in ("", ".", "..") for p in parts[:-1]) or parts[-1] in (".", ".."):
            raise ValueError(f"invalid object key {key!r}")
        return self.root.joinpath(*parts)

    def _commit(self, key: str, fill: Callable[[io.BufferedWriter], None]) -> ObjectInfo:
        dest = self._path(key)
        dest.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=dest.parent, prefix=".tmp-")
        digest = hashlib.md5(usedforsecurity=False)
        try:
            with os.fdopen(fd, "wb") as raw:
                writer = _HashingWriter(raw, digest)
                fill(writer)
                raw.flush()
                if key.startswith(self.durable_prefixes):
                    os.fsync(raw.fileno())
            os.replace(tmp, dest)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        info = ObjectInfo(key, dest.stat().st_size, f'"{digest.hexdigest()}"')
        if self._notify is not None and key.startswith(self._notify_prefix):
            with self._lock:
                self._seq += 1
                seq = self._seq
            self._notify(events.object_created(self.bucket, key, info.size, info.etag, region=self._region,
                                               sequencer=seq))
        return info

    def put_bytes(self, key: str, data: bytes) -> ObjectInfo:
        return self._commit(key, lambda w: w.write(data))

    def put_file(self, key: str, path: Path) -> ObjectInfo:
        def copy(w) -> None:
            with open(path, "rb") as src:
                while chunk := src.read(_CHUNK):
                    w.write(chunk)
        return self._commit(key, copy)

    def get_bytes(self, key: str) -> bytes:
        try:
            return self._path(key).read_bytes()
        except FileNotFoundError:
            raise NotFound(f"no object {key!r}") from None

    def download(self, key: str, dest: Path) -> None:
        try:
            shutil.copyfile(self._path(key), dest)
        except FileNotFoundError:
            raise NotFound(f"no object {key!r}") from None

    def exists(self, key: str) -> bool:
        return self._path(key).is_file()

    def head(self, key: str) -> ObjectInfo | None:
        path = self._path(key)
        if not path.is_file():
            return None
        digest = hashlib.md5(usedforsecurity=False)
        with open(path, "rb") as f:
            while chunk := f.read(_CHUNK):
                digest.update(chunk)
        return ObjectInfo(key, path.stat().st_size, f'"{digest.hexdigest()}"')

    def list(self, prefix: str) -> Iterator[ObjectInfo]:
        """Objects whose key starts with ``prefix``, in key order (no ETags: see :meth:`head`)."""
        base = self.root
        head, _, _ = prefix.rpartition("/")
        start = self._path(head + "/x").parent if head else base
        if not start.is_dir():
            return
        found = []
        for dirpath, _dirs, files in os.walk(start):
            for name in files:
                if name.startswith(".tmp-"):
                    continue  # an object being written
                path = Path(dirpath, name)
                key = path.relative_to(base).as_posix()
                if key.startswith(prefix):
                    st = path.stat()
                    found.append(ObjectInfo(key, st.st_size, modified=st.st_mtime_ns / 1e9))
        yield from sorted(found, key=lambda o: o.key)

    def list_prefixes(self, prefix: str) -> list[str]:
        """Sub-prefixes one level below ``prefix`` (which ends in ``/``), like S3's delimiter listing."""
        start = self._path(prefix + "x").parent
        if not start.is_dir():
            return []
        return sorted(prefix + p.name + "/" for p in start.iterdir() if p.is_dir())

    def delete(self, key: str) -> None:
        self._path(key).unlink(missing_ok=True)

    def delete_prefix(self, prefix: str) -> int:
        keys = [o.key for o in self.list(prefix)]
        for key in keys:
            self.delete(key)
        return len(keys)

    def read_parquet(self, key: str) -> pa.Table:
        try:
            return pq.read_table(self._path(key))
        except FileNotFoundError:
            raise NotFound(f"no object {key!r}") from None

    def write_parquet(self, key: str, table: pa.Table) -> ObjectInfo:
        return self._commit(key, lambda w: pq.write_table(table, w))


class _HashingWriter(io.RawIOBase):
    """A file wrapper that hashes what passes through (for the ETag, without a second read)."""

    def __init__(self, raw, digest) -> None:
        self._raw, self._digest = raw, digest

    def writable(self) -> bool:
        return True

    def write(self, b) -> int:
        self._digest.update(b)
        return self._raw.write(b)

    def tell(self) -> int:
        return self._raw.tell()


class S3Store:
    """A bucket on an S3 endpoint, through a boto3 client made by :func:`wavebench.pipeline.factories.s3_client`.

    Notifications are the bucket's own (configured by :mod:`wavebench.pipeline.provision` or the SAM
    template); this class never emits events.
    """

    remote = True

    def __init__(self, client, bucket: str) -> None:
        self.client = client
        self.bucket = bucket

    def _missing(self, exc: Exception) -> bool:
        code = getattr(exc, "response", {}).get("Error", {}).get("Code", "")
        return code in ("NoSuchKey", "404", "NotFound")

    def put_bytes(self, key: str, data: bytes) -> ObjectInfo:
        resp = self.client.put_object(Bucket=self.bucket, Key=key, Body=data)
        return ObjectInfo(key, len(data), resp.get("ETag"))

    def put_file(self, key: str, path: Path) -> ObjectInfo:
        # upload_file switches to multipart for large runs instead of holding them in memory.
        self.client.upload_file(str(path), self.bucket, key)
        head = self.head(key)
        return head or ObjectInfo(key, Path(path).stat().st_size)

    def get_bytes(self, key: str) -> bytes:
        try:
            return self.client.get_object(Bucket=self.bucket, Key=key)["Body"].read()
        except self.client.exceptions.NoSuchKey:
            raise NotFound(f"no object {key!r}") from None

    def download(self, key: str, dest: Path) -> None:
        try:
            self.client.download_file(self.bucket, key, str(dest))
        except Exception as exc:
            if self._missing(exc):
                raise NotFound(f"no object {key!r}") from None
            raise

    def head(self, key: str) -> ObjectInfo | None:
        try:
            resp = self.client.head_object(Bucket=self.bucket, Key=key)
        except Exception as exc:
            if self._missing(exc):
                return None
            raise
        return ObjectInfo(key, resp["ContentLength"], resp.get("ETag"))

    def exists(self, key: str) -> bool:
        return self.head(key) is not None

    def list(self, prefix: str) -> Iterator[ObjectInfo]:
        for page in self.client.get_paginator("list_objects_v2").paginate(Bucket=self.bucket, Prefix=prefix):
            for obj in page.get("Contents", []):
                yield ObjectInfo(obj["Key"], obj["Size"], obj.get("ETag"), obj["LastModified"].timestamp())

    def list_prefixes(self, prefix: str) -> list[str]:
        out = []
        for page in self.client.get_paginator("list_objects_v2").paginate(
                Bucket=self.bucket, Prefix=prefix, Delimiter="/"):
            out += [p["Prefix"] for p in page.get("CommonPrefixes", [])]
        return sorted(out)

    def delete(self, key: str) -> None:
        self.client.delete_object(Bucket=self.bucket, Key=key)

    def delete_prefix(self, prefix: str) -> int:
        keys = [o.key for o in self.list(prefix)]
        for i in range(0, len(keys), 1000):  # DeleteObjects takes at most 1000 keys
            self.client.delete_objects(Bucket=self.bucket, Delete={
                "Objects": [{"Key": k} for k in keys[i:i + 1000]], "Quiet": True})
        return len(keys)

    def read_parquet(self, key: str) -> pa.Table:
        return pq.read_table(pa.BufferReader(self.get_bytes(key)))

    def write_parquet(self, key: str, table: pa.Table) -> ObjectInfo:
        sink = pa.BufferOutputStream()
        pq.write_table(table, sink)
        return self.put_bytes(key, sink.getvalue().to_pybytes())
