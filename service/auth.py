"""API keys: who is calling. A job (and an upload) belongs to the key that created it.

Keys come as ``Authorization: Bearer <key>`` or ``X-API-Key: <key>``. The server keeps
only their SHA-256 (:func:`~.settings.hash_key`), which is also the owner stored with
each job. With no keys configured the server is open (loopback, or ``--no-auth``) and
every caller is the same anonymous owner.
"""

from __future__ import annotations

from starlette.requests import Request

from .errors import AuthError
from .settings import hash_key

__all__ = ["ANONYMOUS", "Auth"]

#: the owner of every job on a server without keys
ANONYMOUS = "anonymous"


class Auth:
    """Checks a request's key against the configured key hashes.

    Parameters
    ----------
    hashes : frozenset of str
        SHA-256 of each accepted key; empty: no auth.
    """

    def __init__(self, hashes: frozenset[str]):
        self.hashes = hashes

    @property
    def enabled(self) -> bool:
        return bool(self.hashes)

    def owner(self, request: Request) -> str:
        """The caller's owner ID; raises :class:`~.errors.AuthError` (401) without a
        known key."""
        if not self.enabled:
            return ANONYMOUS
        key = request.headers.get("x-api-key", "").strip()
        scheme, _, token = request.headers.get("authorization", "").partition(" ")
        if not key and scheme.lower() == "bearer":
            key = token.strip()
        if not key and scheme.strip() and scheme.lower() != "bearer":
            # 'Authorization: KEY' or another scheme ('Basic ...'): a key was meant to be
            # sent, so say what is wrong with it (and never repeat it)
            raise AuthError("the Authorization header needs the Bearer scheme: send the "
                            "API key as 'Authorization: Bearer <key>' or 'X-API-Key: <key>'")
        if not key:
            raise AuthError("an API key is required: send 'Authorization: Bearer <key>' or "
                            "'X-API-Key: <key>'")
        h = hash_key(key)
        if h not in self.hashes:
            raise AuthError("the API key is not valid")
        return h
