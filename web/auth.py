"""API tokens: who may submit runs and who may administer the leaderboard.

Tokens are random strings shown once, when created; only their SHA-256 digest is stored, in a
SQLite ``tokens`` table inside the data directory, so a copied database does not leak working
tokens. Reading the leaderboard is public; submitting needs any token; marking baselines,
re-processing and deleting need an admin token.
"""

from __future__ import annotations

import hashlib
import secrets
import sqlite3
from contextlib import closing
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from fastapi import Request, Security
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from wavebench.core.errors import Forbidden, InvalidInput, Unauthorized

#: File name of the token database inside the data directory.
TOKENS_DB = "tokens.sqlite"

#: Prefix of every token, so a leaked one is recognisable in logs and secret scanners.
TOKEN_PREFIX = "wb_"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS tokens (
    digest     TEXT PRIMARY KEY,
    name       TEXT NOT NULL,
    admin      INTEGER NOT NULL,
    created_at TEXT NOT NULL
)
"""


@dataclass(frozen=True)
class Principal:
    """The holder of a valid token.

    Attributes:
        name: the name given when the token was created; recorded as the run's submitter.
        admin: may mark baselines, re-process and delete runs.
    """

    name: str
    admin: bool


def digest(token: str) -> str:
    """Hex SHA-256 of a token: the only form in which tokens are stored."""
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


class TokenStore:
    """Tokens in a SQLite file; each call opens its own connection, so threads may share it."""

    def __init__(self, path: Path) -> None:
        """Open (and create if needed) the token database at ``path``."""
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with closing(self._connect()) as con, con:
            con.execute(_SCHEMA)

    @classmethod
    def in_data_dir(cls, data_dir: Path) -> TokenStore:
        """The token store of a data directory (``<data_dir>/tokens.sqlite``)."""
        return cls(Path(data_dir) / TOKENS_DB)

    def _connect(self) -> sqlite3.Connection:
        return sqlite3.connect(self.path, timeout=10.0)

    def create(self, name: str, admin: bool = False) -> str:
        """Create a token and return it; it cannot be recovered later.

        Args:
            name: who holds it (shown as the submitter of their runs).
            admin: whether it may administer runs.

        Raises:
            InvalidInput: the name is empty.
        """
        name = name.strip()
        if not name:
            raise InvalidInput("a token needs a non-empty name")
        token = TOKEN_PREFIX + secrets.token_urlsafe(32)
        with closing(self._connect()) as con, con:
            con.execute(
                "INSERT INTO tokens (digest, name, admin, created_at) VALUES (?, ?, ?, ?)",
                (digest(token), name, int(admin), datetime.now(UTC).isoformat()),
            )
        return token

    def lookup(self, token: str) -> Principal | None:
        """The holder of ``token``, or None when it is unknown."""
        with closing(self._connect()) as con:
            row = con.execute("SELECT name, admin FROM tokens WHERE digest = ?", (digest(token),)).fetchone()
        return Principal(name=row[0], admin=bool(row[1])) if row else None

    def names(self) -> list[Principal]:
        """Every token holder, oldest first."""
        with closing(self._connect()) as con:
            rows = con.execute("SELECT name, admin FROM tokens ORDER BY created_at").fetchall()
        return [Principal(name=n, admin=bool(a)) for n, a in rows]


#: Declares the bearer scheme in the OpenAPI schema; errors are ours, hence auto_error=False.
bearer_scheme = HTTPBearer(auto_error=False, description="API token from `wavebench token create`")


def _principal(request: Request, credentials: HTTPAuthorizationCredentials | None) -> Principal:
    if credentials is None or not credentials.credentials:
        raise Unauthorized("this action needs an API token: send 'Authorization: Bearer <token>'")
    store: TokenStore = request.app.state.tokens
    principal = store.lookup(credentials.credentials)
    if principal is None:
        raise Unauthorized("the API token is not valid")
    return principal


def require_submitter(
    request: Request, credentials: HTTPAuthorizationCredentials | None = Security(bearer_scheme)
) -> Principal:
    """FastAPI dependency: any valid token; raises Unauthorized (401) without one."""
    return _principal(request, credentials)


def require_admin(
    request: Request, credentials: HTTPAuthorizationCredentials | None = Security(bearer_scheme)
) -> Principal:
    """FastAPI dependency: a valid admin token; 401 without a valid token, 403 for a submitter's."""
    principal = _principal(request, credentials)
    if not principal.admin:
        raise Forbidden(f"token {principal.name!r} may submit runs but this action needs an admin token")
    return principal
