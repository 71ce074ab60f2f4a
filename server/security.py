"""Passwords and tokens.

* Passwords are hashed with scrypt (``hashlib.scrypt``, RFC 7914) with a per-password 16-byte salt.
  The stored string carries its parameters (``scrypt$<log2 n>$<r>$<p>$<salt>$<hash>``), so the cost
  can be raised later without invalidating existing accounts. The default n = 2^15, r = 8 (32 MiB,
  about 0.15 s on this project's 2-core test machine).
* :func:`same_origin` decides whether a browser request's ``Origin`` names this server.
* Login and participant tokens are ``secrets.token_urlsafe``: 256 bits for logins, 192 bits for
  participant links (the brief asks for at least 128). Only their SHA-256 is stored, so a database
  dump does not reveal a working link; a plain hash suffices because the tokens are random.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import secrets

from server.kernel.errors import TeleopStudyError

SCRYPT_LOG2_N = 15
SCRYPT_R = 8
SCRYPT_P = 1
SALT_BYTES = 16
KEY_BYTES = 32
PARTICIPANT_TOKEN_BYTES = 24  # 192 bits
LOGIN_TOKEN_BYTES = 32  # 256 bits
MIN_PASSWORD_LENGTH = 10


class WeakPasswordError(TeleopStudyError, ValueError):
    """A new password is too short."""


def _b64(data: bytes) -> str:
    return base64.urlsafe_b64encode(data).decode().rstrip("=")


def _unb64(text: str) -> bytes:
    return base64.urlsafe_b64decode(text + "=" * (-len(text) % 4))


def _scrypt(password: str, salt: bytes, log2_n: int, r: int, p: int) -> bytes:
    n = 1 << log2_n
    return hashlib.scrypt(
        password.encode("utf-8"), salt=salt, n=n, r=r, p=p, maxmem=256 * n * r * p, dklen=KEY_BYTES
    )


def hash_password(password: str) -> str:
    """The storable scrypt hash of ``password`` (at least :data:`MIN_PASSWORD_LENGTH` characters)."""
    if len(password) < MIN_PASSWORD_LENGTH:
        raise WeakPasswordError(f"passwords need at least {MIN_PASSWORD_LENGTH} characters, got {len(password)}")
    salt = secrets.token_bytes(SALT_BYTES)
    key = _scrypt(password, salt, SCRYPT_LOG2_N, SCRYPT_R, SCRYPT_P)
    return f"scrypt${SCRYPT_LOG2_N}${SCRYPT_R}${SCRYPT_P}${_b64(salt)}${_b64(key)}"


def verify_password(password: str, stored: str) -> bool:
    """Whether ``password`` matches a hash from :func:`hash_password` (constant-time comparison)."""
    try:
        scheme, log2_n, r, p, salt, key = stored.split("$")
        if scheme != "scrypt":
            return False
        expected = _unb64(key)
        actual = _scrypt(password, _unb64(salt), int(log2_n), int(r), int(p))
    except (ValueError, TypeError):
        return False
    return hmac.compare_digest(actual, expected)


def dummy_verify(password: str) -> None:
    """Spend the time of a real verification, so unknown usernames are not revealed by timing."""
    _scrypt(password, b"\0" * SALT_BYTES, SCRYPT_LOG2_N, SCRYPT_R, SCRYPT_P)


def new_participant_token() -> str:
    """A fresh participant link token (192 random bits, URL-safe)."""
    return secrets.token_urlsafe(PARTICIPANT_TOKEN_BYTES)


def new_login_token() -> str:
    """A fresh login token (256 random bits, URL-safe)."""
    return secrets.token_urlsafe(LOGIN_TOKEN_BYTES)


def new_password() -> str:
    """A random password for a new account (20 URL-safe characters, 120 bits)."""
    return secrets.token_urlsafe(15)


def token_digest(token: str) -> str:
    """What the database stores of a token: its SHA-256 in hex."""
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


def same_origin(origin: str, host: str, public_base_url: str | None) -> bool:
    """Whether the ``Origin`` header ``origin`` names this server: its own ``Host`` (http or https)
    or the public base URL it is reached through."""
    allowed = {f"http://{host}", f"https://{host}"}
    if public_base_url:
        allowed.add(public_base_url.rstrip("/"))
    return origin.rstrip("/") in allowed
