"""Exceptions raised by the client.

Every failure is a :class:`LoreError` with the HTTP ``status`` (``None`` when no answer came), the server's
stable ``code`` (``invalid_image``, ``not_found``, ``forbidden``, ...) and its ``message``. Subclasses group
the codes by what a caller does about them.
"""

from __future__ import annotations

from typing import Any, Dict, Optional, Type


class LoreError(Exception):
    """A refused request, a server failure or a transport failure."""

    def __init__(
        self,
        status: Optional[int],
        code: str,
        message: str,
        *,
        retry_after: Optional[float] = None,
    ) -> None:
        super().__init__(f"{code}: {message}" if status is None else f"{status} {code}: {message}")
        self.status = status
        self.code = code
        self.message = message
        self.retry_after = retry_after


class AuthError(LoreError):
    """401 or 403: the key is missing or unknown, or its role may not do this."""


class UnauthenticatedError(AuthError):
    """401 ``unauthenticated``: no key, a malformed header or an unknown key."""


class ForbiddenError(AuthError):
    """403 ``forbidden``: the key's role is below the one the operation needs."""


class NotFoundError(LoreError):
    """404: no such session, class, view or queued unknown (``not_found``, ``unknown_not_found``)."""


class InvalidInputError(LoreError):
    """A 4xx refusal of the request itself: a bad image, label, body or size."""


class ConflictError(LoreError):
    """409: the state does not allow it (``conflict``, ``model_mismatch``, ``read_only_replica``, ...)."""


class RateLimitedError(LoreError):
    """429: ``rate_limited``, ``overloaded`` or ``session_memory_exhausted``; see ``retry_after``."""


class UnavailableError(LoreError):
    """503: not ready, shutting down, or the fleet could not confirm a write."""


class ServerError(LoreError):
    """Any other 5xx: a model, storage or internal failure on the server."""


class TransportError(LoreError):
    """No HTTP answer: the connection failed, TLS was refused or the request timed out."""


class TimeoutError(TransportError):  # noqa: A001 - scoped to this module's namespace on purpose
    """The request took longer than the client's timeout."""


_BY_STATUS: Dict[int, Type[LoreError]] = {
    401: UnauthenticatedError,
    403: ForbiddenError,
    404: NotFoundError,
    409: ConflictError,
    429: RateLimitedError,
    503: UnavailableError,
}


def error_for(status: int, body: Any, retry_after: Optional[str] = None) -> LoreError:
    """The exception for an error answer; ``body`` is the decoded JSON, or ``None`` when it was not JSON."""
    code = f"http_{status}"
    message = ""
    if isinstance(body, dict):
        detail = body.get("error")
        if isinstance(detail, dict):
            code = str(detail.get("code", code))
            message = str(detail.get("message", ""))
    cls = _BY_STATUS.get(status)
    if cls is None:
        if 400 <= status < 500:
            cls = InvalidInputError
        elif status >= 500:
            cls = ServerError
        else:
            cls = LoreError
    after: Optional[float] = None
    if retry_after is not None:
        try:
            after = float(retry_after)
        except ValueError:
            after = None
    return cls(status, code, message, retry_after=after)


__all__ = [
    "AuthError",
    "ConflictError",
    "ForbiddenError",
    "InvalidInputError",
    "LoreError",
    "NotFoundError",
    "RateLimitedError",
    "ServerError",
    "TimeoutError",
    "TransportError",
    "UnauthenticatedError",
    "UnavailableError",
    "error_for",
]
