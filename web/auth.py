"""API tokens: who may submit runs and who may administer the leaderboard.

Tokens are random strings shown once, when created; only their SHA-256 digest is stored, in a
SQLite ``tokens`` table inside the data directory, so a copied database does not leak working
tokens. Reading the leaderboard is public; submitting needs any token; marking baselines,
re-processing and deleting need an admin token.

A token may carry an expiry (``expires_at``, UTC) and may be revoked (``revoked_at``); either
makes it a 401 whose message says which, so its holder knows to ask for a new one. Revoked tokens
stay in the table, so ``wavebench token list`` shows when and whose.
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
    created_at TEXT NOT NULL,
    expires_at TEXT,
    revoked_at TEXT
)
"""

#: Columns added after the first release: a token database written before them gains them on open.
_ADDED_COLUMNS = ("expires_at", "revoked_at")


@dataclass(frozen=True)
class Principal:
    """The holder of a valid token.

    Attributes:
        name: the name given when the token was created; recorded as the run's submitter.
        admin: may mark baselines, re-process and delete runs.
    """

    name: str
    admin: bool


@dataclass(frozen=True)
class TokenInfo:
    """One stored token, as ``wavebench token list`` shows it (the token itself is not stored).

    Attributes:
        name: its holder.
        admin: whether it may administer runs.
        created_at: when it was created (UTC).
        expires_at: when it stops working (UTC), or None for never.
        revoked_at: when it was revoked (UTC), or None.
    """

    name: str
    admin: bool
    created_at: datetime
    expires_at: datetime | None
    revoked_at: datetime | None

    def state(self, now: datetime | None = None) -> str:
        """``active``, ``expired`` or ``revoked`` at ``now`` (default: the current time)."""
        if self.revoked_at is not None:
            return "revoked"
        if self.expires_at is not None and self.expires_at <= (now or datetime.now(UTC)):
            return "expired"
        return "active"

    def to_dict(self, now: datetime | None = None) -> dict:
        """The ``--json`` shape of ``wavebench token list``."""
        return {"name": self.name, "admin": self.admin, "state": self.state(now),
                "created_at": self.created_at.isoformat(),
                "expires_at": self.expires_at.isoformat() if self.expires_at else None,
                "revoked_at": self.revoked_at.isoformat() if self.revoked_at else None}


def _utc(text: str | None) -> datetime | None:
    if text is None:
        return None
    moment = datetime.fromisoformat(text)
    return moment if moment.tzinfo else moment.replace(tzinfo=UTC)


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
            present = {row[1] for row in con.execute("PRAGMA table_info(tokens)")}
            for column in _ADDED_COLUMNS:
                if column not in present:
                    con.execute(f"ALTER TABLE tokens ADD COLUMN {column} TEXT")  # a name from the tuple above

    @classmethod
    def in_data_dir(cls, data_dir: Path) -> TokenStore:
        """The token store of a data directory (``<data_dir>/tokens.sqlite``)."""
        return cls(Path(data_dir) / TOKENS_DB)

    def _connect(self) -> sqlite3.Connection:
        return sqlite3.connect(self.path, timeout=10.0)

    def create(self, name: str, admin: bool = False, expires_at: datetime | None = None) -> str:
        """Create a token and return it; it cannot be recovered later.

        Args:
            name: who holds it (shown as the submitter of their runs).
            admin: whether it may administer runs.
            expires_at: when it stops working (a naive time is taken as UTC); None for never.

        Raises:
            InvalidInput: the name is empty.
        """
        name = name.strip()
        if not name:
            raise InvalidInput("a token needs a non-empty name")
        if expires_at is not None and expires_at.tzinfo is None:
            expires_at = expires_at.replace(tzinfo=UTC)
        token = TOKEN_PREFIX + secrets.token_urlsafe(32)
        with closing(self._connect()) as con, con:
            con.execute(
                "INSERT INTO tokens (digest, name, admin, created_at, expires_at) VALUES (?, ?, ?, ?, ?)",
                (digest(token), name, int(admin), datetime.now(UTC).isoformat(),
                 expires_at.astimezone(UTC).isoformat() if expires_at else None),
            )
        return token

    def _row(self, token: str) -> tuple | None:
        with closing(self._connect()) as con:
            return con.execute("SELECT name, admin, expires_at, revoked_at FROM tokens WHERE digest = ?",
                               (digest(token),)).fetchone()

    def lookup(self, token: str) -> Principal | None:
        """The holder of ``token``, or None when it is unknown, expired or revoked."""
        try:
            return self.authenticate(token)
        except Unauthorized:
            return None

    def authenticate(self, token: str, now: datetime | None = None) -> Principal:
        """The holder of a working ``token``.

        Raises:
            Unauthorized: the token is unknown, revoked or expired; the message says which.
        """
        row = self._row(token)
        if row is None:
            raise Unauthorized("the API token is not valid")
        name, admin, expires_at, revoked_at = row
        if revoked_at is not None:
            raise Unauthorized(f"the API token of {name!r} was revoked at {revoked_at}; ask for a new one")
        expiry = _utc(expires_at)
        if expiry is not None and expiry <= (now or datetime.now(UTC)):
            raise Unauthorized(f"the API token of {name!r} expired at {expiry.isoformat()}; ask for a new one")
        return Principal(name=name, admin=bool(admin))

    def names(self) -> list[Principal]:
        """Every holder of a working token, oldest first."""
        return [Principal(name=t.name, admin=t.admin) for t in self.tokens() if t.state() == "active"]

    def tokens(self) -> list[TokenInfo]:
        """Every stored token, revoked and expired ones included, oldest first."""
        with closing(self._connect()) as con:
            rows = con.execute("SELECT name, admin, created_at, expires_at, revoked_at FROM tokens "
                               "ORDER BY created_at").fetchall()
        return [TokenInfo(name=n, admin=bool(a), created_at=_utc(c), expires_at=_utc(e), revoked_at=_utc(r))
                for n, a, c, e, r in rows]

    def revoke(self, name: str) -> int:
        """Revoke every token of ``name`` not revoked yet; returns how many were revoked."""
        with closing(self._connect()) as con, con:
            cursor = con.execute("UPDATE tokens SET revoked_at = ? WHERE name = ? AND revoked_at IS NULL",
                                 (datetime.now(UTC).isoformat(), name.strip()))
        return cursor.rowcount


#: Declares the bearer scheme in the OpenAPI schema; errors are ours, hence auto_error=False.
bearer_scheme = HTTPBearer(auto_error=False, description="API token from `wavebench token create`")


def _principal(request: Request, credentials: HTTPAuthorizationCredentials | None) -> Principal:
    if credentials is None or not credentials.credentials:
        raise Unauthorized("this action needs an API token: send 'Authorization: Bearer <token>'")
    store: TokenStore = request.app.state.tokens
    return store.authenticate(credentials.credentials)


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
