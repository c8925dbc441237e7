"""Uploads that lie at the transport level, over raw sockets: wrong Content-Length, a byte-by-byte client.

Every socket has a timeout, every wait a deadline. After a client vanishes the server cleans up on
its own schedule, so the store is watched until it is back to what it was (bounded by
:data:`DEADLINE_S`); what is asserted is that it gets there and that nothing was stored.
"""

from __future__ import annotations

import socket
import time
from urllib.parse import urlsplit

import httpx
from adversary import stored
from corpus import SCENARIO, csv

from wavebench.web.paths import API_PREFIX

#: [s] longest wait for the server to notice a vanished client and drop its spool.
DEADLINE_S = 10.0
BOUNDARY = "transport-boundary-41"


def _multipart(body: bytes) -> bytes:
    return (f'--{BOUNDARY}\r\nContent-Disposition: form-data; name="scenario_id"\r\n\r\n{SCENARIO}\r\n'
            f'--{BOUNDARY}\r\nContent-Disposition: form-data; name="controller"\r\n\r\nidm\r\n'
            f'--{BOUNDARY}\r\nContent-Disposition: form-data; name="file"; filename="run.csv"\r\n'
            "Content-Type: text/csv\r\n\r\n").encode() + body + f"\r\n--{BOUNDARY}--\r\n".encode()


def _head(service, length: int) -> bytes:
    host = urlsplit(service.url).netloc
    return (f"POST {API_PREFIX}/runs HTTP/1.1\r\nHost: {host}\r\nAuthorization: Bearer {service.token}\r\n"
            f"Content-Type: multipart/form-data; boundary={BOUNDARY}\r\nContent-Length: {length}\r\n"
            "Connection: close\r\n\r\n").encode()


def _connect(service) -> socket.socket:
    parts = urlsplit(service.url)
    return socket.create_connection((parts.hostname, parts.port), timeout=10)


def _answer(sock: socket.socket) -> bytes:
    """Everything the server sends until it closes (bounded by the socket's timeout)."""
    chunks = []
    while chunk := sock.recv(65536):
        chunks.append(chunk)
    return b"".join(chunks)


def _settles(service, before: set[str]) -> bool:
    deadline = time.monotonic() + DEADLINE_S
    while stored(service) != before:
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def _healthy(service) -> bool:
    return httpx.get(f"{service.url}/healthz", timeout=5).json() == {"status": "ok"}


def test_a_body_shorter_than_its_content_length_then_a_close_stores_nothing(service) -> None:
    before = stored(service)
    body = _multipart(csv(steps=50, vehicles=4))
    with _connect(service) as sock:
        sock.sendall(_head(service, len(body) + 10_000) + body)
        sock.shutdown(socket.SHUT_WR)  # the client is gone before the promised bytes
        answer = _answer(sock)
    assert answer == b"", answer  # the server drops the request: no answer, above all no 202
    assert _settles(service, before), stored(service) - before
    assert _healthy(service)


def test_a_body_longer_than_its_content_length_is_cut_there_and_refused(service) -> None:
    before = stored(service)
    body = _multipart(csv(steps=50, vehicles=4))
    with _connect(service) as sock:
        # The declared length ends inside the file part: the closing boundary never arrives.
        sock.sendall(_head(service, len(body) // 2) + body)
        answer = _answer(sock)
    assert answer.startswith(b"HTTP/1.1 400"), answer[:200]
    assert b"the multipart body has no file part" in answer, answer  # the part never ended
    assert _settles(service, before), stored(service) - before
    assert _healthy(service)


def test_a_client_sending_byte_by_byte_does_not_stop_others_and_leaves_nothing(service) -> None:
    before = stored(service)
    body = _multipart(csv(steps=50, vehicles=4))
    request = _head(service, len(body)) + body
    with _connect(service) as sock:
        sock.sendall(request[: len(request) // 2])
        for k in range(len(request) // 2, len(request) // 2 + 200):  # 200 single bytes, slowly
            sock.sendall(request[k: k + 1])
            if k % 50 == 0:
                assert _healthy(service)  # others are answered while this upload crawls
            time.sleep(0.002)
    # The slow client gave up half-way: its spool must go and nothing be stored.
    assert _settles(service, before), stored(service) - before
    assert _healthy(service)
