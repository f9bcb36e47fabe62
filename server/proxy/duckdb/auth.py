"""Who may log in to the embedded DuckDB backend: SCRAM-SHA-256 (RFC 5802, RFC 7677), as PostgreSQL does it.

The PostgreSQL backend relays authentication to the server; the embedded backend has no
server to ask, so it keeps the logins itself (`RLQOPT_DUCK_USERS`) and runs the server
side of the exchange PostgreSQL uses by default, so psql, libpq and every driver that
logs in to PostgreSQL 14+ log in here unchanged. Only SCRAM is offered: cleartext and
md5 would let a listener (or a stolen users list, for md5) log in. A login can be kept
as a SCRAM verifier, exactly as `pg_authid.rolpassword` stores it, so no plaintext has
to be configured. Channel binding (SCRAM-SHA-256-PLUS) is not offered; the TLS of
`--tls-cert` protects the channel itself.

Trust (no password) has to be asked for (`RLQOPT_DUCK_TRUST`) and is refused at start
on any address but loopback, where only local users can connect.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import ipaddress
import secrets
import stringprep
import struct
import unicodedata
from collections.abc import Mapping
from dataclasses import dataclass, field

from rlqopt.server.proxy import wire
from rlqopt.server.proxy.conn import Conn
from rlqopt.server.proxy.wire import ProtocolViolation

MECHANISM = "SCRAM-SHA-256"
ITERATIONS = 4096  # PostgreSQL's scram_iterations default
_SASL, _SASL_CONTINUE, _SASL_FINAL = 10, 11, 12
_MAX_SASL_MESSAGE = 8192  # a client-first or client-final message is a few hundred bytes


class LoginRefused(Exception):
    """The client did not prove a configured login; `code` is the SQLSTATE of the FATAL error it gets."""

    def __init__(self, message: str, code: str) -> None:
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class Credential:
    """A SCRAM verifier: what the server keeps to check a password without knowing it."""

    iterations: int
    salt: bytes
    stored_key: bytes
    server_key: bytes

    @classmethod
    def from_password(cls, password: str, *, salt: bytes | None = None, iterations: int = ITERATIONS) -> Credential:
        salt = salt if salt is not None else secrets.token_bytes(16)
        salted = hashlib.pbkdf2_hmac("sha256", _saslprep(password).encode(), salt, iterations)
        client_key = hmac.digest(salted, b"Client Key", "sha256")
        return cls(iterations, salt, hashlib.sha256(client_key).digest(), hmac.digest(salted, b"Server Key", "sha256"))

    @classmethod
    def parse(cls, secret: str) -> Credential:
        """A PostgreSQL verifier (`SCRAM-SHA-256$<iterations>:<salt>$<StoredKey>:<ServerKey>`) or a password."""
        if not secret.startswith(MECHANISM + "$"):
            return cls.from_password(secret)
        try:
            _, params, keys = secret.split("$")
            iterations, salt = params.split(":")
            stored, server = keys.split(":")
            decoded = [base64.b64decode(v, validate=True) for v in (salt, stored, server)]
            if int(iterations) < 1 or len(decoded[1]) != 32 or len(decoded[2]) != 32:
                raise ValueError
        except ValueError:
            shape = "SCRAM-SHA-256$<iterations>:<salt>$<StoredKey>:<ServerKey>"
            raise ValueError(f"a SCRAM verifier reads {shape}") from None
        return cls(int(iterations), decoded[0], decoded[1], decoded[2])


@dataclass(frozen=True)
class DuckAuth:
    """The embedded backend's logins; `trust` lets anyone in, and is only valid on loopback (`check_listen`)."""

    users: Mapping[str, Credential] = field(default_factory=dict)
    trust: bool = False

    @classmethod
    def from_text(cls, users: str, *, trust: bool = False) -> DuckAuth:
        """`user:secret,user:secret` (a secret holds no comma; a user name no colon), as in RLQOPT_DUCK_USERS."""
        parsed: dict[str, Credential] = {}
        for entry in filter(None, (e.strip() for e in users.split(","))):
            user, sep, secret = entry.partition(":")
            if not sep or not user or not secret:
                raise ValueError(f"a login reads user:password or user:<SCRAM verifier>, got {user or entry!r}")
            parsed[user] = Credential.parse(secret)
        return cls(parsed, trust)

    def check_listen(self, host: str) -> None:
        """Refuse a configuration that would let anyone in from the network, or nobody at all."""
        if self.trust and not is_loopback(host):
            raise ValueError(
                f"trust authentication (RLQOPT_DUCK_TRUST) is only allowed on a loopback address, not {host!r}: "
                "listen on 127.0.0.1, or configure logins in RLQOPT_DUCK_USERS"
            )
        if not self.trust and not self.users:
            raise ValueError("the embedded DuckDB backend has no logins: set RLQOPT_DUCK_USERS (user:password,...)")


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a name other than localhost, or "" (every address): not provably local


def verifier(password: str, *, salt: bytes | None = None, iterations: int = ITERATIONS) -> str:
    """The verifier for `password`, as PostgreSQL writes it: what to put in RLQOPT_DUCK_USERS instead of it."""
    c = Credential.from_password(password, salt=salt, iterations=iterations)
    b64 = [base64.b64encode(v).decode() for v in (c.salt, c.stored_key, c.server_key)]
    return f"{MECHANISM}${c.iterations}:{b64[0]}${b64[1]}:{b64[2]}"


_MOCK_SECRET = secrets.token_bytes(32)  # per process: an unknown user's salt is stable, as a real user's is


def _mock_credential(user: str) -> Credential:
    """A made-up verifier for a user that does not exist, as PostgreSQL's scram_mock_salt makes one.

    Its salt depends on the name only, so two attempts see the same salt as they would for a real user
    (a fresh salt each time would tell which names exist), and no PBKDF2 runs: the login is refused anyway,
    and hashing on the event loop for every unknown name would let anyone stall every session.
    """
    salt = hmac.digest(_MOCK_SECRET, user.encode(), "sha256")[:16]
    return Credential(ITERATIONS, salt, secrets.token_bytes(32), secrets.token_bytes(32))


async def authenticate(client: Conn, user: str, auth: DuckAuth, timeout_s: float) -> None:
    """Run the exchange up to (not including) AuthenticationOk; LoginRefused if the client did not prove `user`.

    An unknown user goes through the whole exchange against a made-up verifier and is
    refused with the same message as a wrong password, as PostgreSQL does, so the
    answer does not tell which user names exist.
    """
    if auth.trust:
        return
    credential = auth.users.get(user)
    known = credential is not None
    if credential is None:
        credential = _mock_credential(user)
    client.write(wire.message(b"R", struct.pack("!I", _SASL) + MECHANISM.encode() + b"\0\0"))
    initial = await _read_sasl(client, timeout_s)
    mechanism, data = _initial_response(initial)
    if mechanism != MECHANISM:
        raise LoginRefused(f"SASL authentication mechanism {mechanism!r} is not supported", "28000")
    gs2_header, client_first_bare, client_nonce = _client_first(data)
    nonce = client_nonce + base64.b64encode(secrets.token_bytes(18)).decode()
    salt = base64.b64encode(credential.salt).decode()
    server_first = f"r={nonce},s={salt},i={credential.iterations}"
    client.write(wire.message(b"R", struct.pack("!I", _SASL_CONTINUE) + server_first.encode()))
    final = (await _read_sasl(client, timeout_s)).decode(errors="replace")
    without_proof, _, proof_b64 = final.rpartition(",p=")
    attrs = dict(part.split("=", 1) for part in without_proof.split(",") if "=" in part)
    if attrs.get("c") != base64.b64encode(gs2_header.encode()).decode() or attrs.get("r") != nonce:
        raise LoginRefused("malformed SCRAM message: channel binding or nonce does not match", "08P01")
    auth_message = f"{client_first_bare},{server_first},{without_proof}".encode()
    try:
        proof = base64.b64decode(proof_b64, validate=True)
    except ValueError:
        proof = b""
    signature = hmac.digest(credential.stored_key, auth_message, "sha256")
    client_key = bytes(a ^ b for a, b in zip(proof, signature, strict=False))
    if not known or len(proof) != 32 or not hmac.compare_digest(hashlib.sha256(client_key).digest(),
                                                                credential.stored_key):  # fmt: skip
        raise LoginRefused(f'password authentication failed for user "{user}"', "28P01")
    server_signature = base64.b64encode(hmac.digest(credential.server_key, auth_message, "sha256")).decode()
    client.write(wire.message(b"R", struct.pack("!I", _SASL_FINAL) + f"v={server_signature}".encode()))


async def _read_sasl(client: Conn, timeout_s: float) -> bytes:
    """The body of the client's next message, which must be a SASL (password-type) message."""
    try:
        header = await client.read_exactly(5, timeout_s)
        kind, length = struct.unpack("!cI", header)
        if kind != b"p":
            raise LoginRefused("expected SASL response, got message type " + repr(kind), "08P01")
        if not 4 <= length <= _MAX_SASL_MESSAGE:
            raise ProtocolViolation(f"invalid SASL message length {length}")
        return await client.read_exactly(length - 4, timeout_s)
    except TimeoutError:
        raise ProtocolViolation(f"authentication did not complete within {timeout_s:g}s") from None


def _initial_response(body: bytes) -> tuple[str, bytes]:
    """(mechanism, client-first-message) of a SASLInitialResponse."""
    end = body.find(b"\0")
    if end < 0 or len(body) < end + 5:
        raise LoginRefused("malformed SASLInitialResponse", "08P01")
    (length,) = struct.unpack_from("!i", body, end + 1)
    data = body[end + 5 :]
    if length != len(data):
        raise LoginRefused("malformed SASLInitialResponse", "08P01")
    return body[:end].decode(errors="replace"), data


def _client_first(data: bytes) -> tuple[str, str, str]:
    """(gs2 header, client-first-message-bare, client nonce); the user name in it is ignored, as PostgreSQL does."""
    text = data.decode(errors="replace")
    flag, _, rest = text.partition(",")
    authzid, _, bare = rest.partition(",")
    if flag.startswith("p"):
        raise LoginRefused("channel binding is not supported by the embedded DuckDB backend", "08P01")
    if flag not in ("n", "y") or authzid:
        raise LoginRefused("malformed SCRAM client-first-message", "08P01")
    attrs = dict(part.split("=", 1) for part in bare.split(",") if "=" in part)
    nonce = attrs.get("r", "")
    if not nonce or not nonce.isprintable() or "," in nonce:
        raise LoginRefused("malformed SCRAM client-first-message: no nonce", "08P01")
    return f"{flag},{authzid},", bare, nonce


def _saslprep(password: str) -> str:
    """RFC 4013 SASLprep, which libpq applies to the password; a password it prohibits is used as it is (as libpq)."""
    if password.isascii():
        return password  # SASLprep leaves printable ASCII unchanged, and libpq leaves control characters
    mapped = "".join(" " if stringprep.in_table_c12(c) else c for c in password if not stringprep.in_table_b1(c))
    normal = unicodedata.normalize("NFKC", mapped)
    prohibited = (
        stringprep.in_table_c12, stringprep.in_table_c21_c22, stringprep.in_table_c3, stringprep.in_table_c4,
        stringprep.in_table_c5, stringprep.in_table_c6, stringprep.in_table_c7, stringprep.in_table_c8,
        stringprep.in_table_c9, stringprep.in_table_a1,
    )  # fmt: skip
    if any(check(c) for c in normal for check in prohibited):
        return password
    bidi = [stringprep.in_table_d1(c) for c in normal]
    if any(bidi) and (not bidi[0] or not bidi[-1] or any(stringprep.in_table_d2(c) for c in normal)):
        return password
    return normal
