"""Role credentials and signed messages: who may command the executor, who may have the planner
publish, and whose state messages a client believes.

Three roles, as a deployment has them (docs/service.md, "Roles and credentials"):

* ``operator``: the lab's client. Signs executor commands and ``publish: true`` plan requests
  with its Ed25519 private key; the executor and the service hold only its public key.
* ``executor``: signs every state message with its own Ed25519 key; clients verify them with
  its public key, so a state message published by anyone else is dropped.
* ``planner``: signs trajectories (HMAC-SHA256 trajectory key shared with the executor,
  :mod:`planner.security`).

A signed message is the JSON object plus ``"auth": {"scheme", "key_id", "issued_at", "nonce",
"signature"}``; the signature covers the canonical JSON (sorted keys, no spaces) of the object
without ``auth.signature``, so every field, the target and the time are bound to it. The receiver
checks the key is one it trusts, the time is within ``window_s`` and the nonce was not seen
before (:class:`ReplayGuard`): a captured message cannot be played again.

Why Ed25519 and not a shared HMAC key: the verifying side (robot PC, planning server) cannot
forge what it verifies, so a compromised executor cannot impersonate the operator.

Keys: ``crp keys init DIR`` writes ``operator.key/.pub``, ``executor.key/.pub`` and
``trajectory.key``; each process takes what its role needs from ``$CRP_KEYS_DIR`` (or flags).
"""

from __future__ import annotations

import base64
import hashlib
import os
import secrets
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from planner.errors import RequestError
from planner.security import canonical

SCHEME = "ed25519"
KEYS_DIR_ENV = "CRP_KEYS_DIR"
ROLES = ("operator", "executor")
DEFAULT_WINDOW_S = 30.0


class AuthError(Exception):
    """A message failed authentication. ``reason``: ``unauthenticated`` (no auth block),
    ``unknown_key``, ``bad_signature``, ``stale`` (outside the time window), ``replay``,
    ``wrong_target`` or ``malformed``."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


def _crypto():
    try:
        from cryptography.hazmat.primitives import serialization
        from cryptography.hazmat.primitives.asymmetric import ed25519
    except ImportError:  # pragma: no cover - a dependency of the package
        raise RequestError("role credentials need the 'cryptography' package (pip install cryptography)") from None
    return serialization, ed25519


def public_key_id(raw_public: bytes) -> str:
    """Short public fingerprint of an Ed25519 public key (names the signer in logs)."""
    return hashlib.sha256(b"crp-ed25519:" + raw_public).hexdigest()[:16]


@dataclass
class Signer:
    """An Ed25519 private key of one role."""

    role: str
    private: Any

    @property
    def raw_public(self) -> bytes:
        serialization, _ = _crypto()
        return self.private.public_key().public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)

    @property
    def key_id(self) -> str:
        return public_key_id(self.raw_public)

    @classmethod
    def generate(cls, role: str) -> "Signer":
        _, ed25519 = _crypto()
        return cls(role, ed25519.Ed25519PrivateKey.generate())

    @classmethod
    def from_file(cls, path: str | Path, role: str) -> "Signer":
        serialization, ed25519 = _crypto()
        try:
            data = Path(path).read_bytes()
        except OSError as exc:
            raise RequestError(f"{role} key {path}: cannot read ({exc.strerror})") from None
        try:
            key = serialization.load_pem_private_key(data, password=None)
        except (ValueError, TypeError) as exc:
            raise RequestError(f"{role} key {path}: not a PEM private key ({exc})") from None
        if not isinstance(key, ed25519.Ed25519PrivateKey):
            raise RequestError(f"{role} key {path}: expected an Ed25519 key (crp keys init makes them)")
        return cls(role, key)

    def private_pem(self) -> bytes:
        serialization, _ = _crypto()
        return self.private.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                          serialization.NoEncryption())

    def public_pem(self) -> bytes:
        serialization, _ = _crypto()
        return self.private.public_key().public_bytes(serialization.Encoding.PEM,
                                                      serialization.PublicFormat.SubjectPublicKeyInfo)

    def sign(self, message: Mapping[str, Any], *, issued_at: float | None = None, nonce: str | None = None) -> dict:
        """``message`` with an ``auth`` block; the signature binds every field."""
        body = {k: v for k, v in message.items() if k != "auth"}
        body["auth"] = {"scheme": SCHEME, "key_id": self.key_id, "role": self.role,
                        "issued_at": time.time() if issued_at is None else float(issued_at),
                        "nonce": nonce or secrets.token_hex(12)}
        body["auth"]["signature"] = base64.b64encode(self.private.sign(canonical(body))).decode("ascii")
        return body

    def sign_bytes(self, data: bytes) -> str:
        return base64.b64encode(self.private.sign(data)).decode("ascii")


class Verifier:
    """The public keys a receiver trusts for one role (key id -> key)."""

    def __init__(self, role: str, public_keys: list[Any] | None = None) -> None:
        self.role = role
        self.keys: dict[str, Any] = {}
        for key in public_keys or []:
            self.add(key)

    def add(self, public_key: Any) -> str:
        serialization, _ = _crypto()
        raw = public_key.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
        kid = public_key_id(raw)
        self.keys[kid] = public_key
        return kid

    @classmethod
    def from_files(cls, role: str, paths: list[str | Path]) -> "Verifier":
        serialization, ed25519 = _crypto()
        verifier = cls(role)
        for path in paths:
            try:
                data = Path(path).read_bytes()
            except OSError as exc:
                raise RequestError(f"{role} public key {path}: cannot read ({exc.strerror})") from None
            try:
                key = serialization.load_pem_public_key(data)
            except (ValueError, TypeError) as exc:
                raise RequestError(f"{role} public key {path}: not a PEM public key ({exc})") from None
            if not isinstance(key, ed25519.Ed25519PublicKey):
                raise RequestError(f"{role} public key {path}: expected an Ed25519 key")
            verifier.add(key)
        return verifier

    @classmethod
    def of(cls, signer: Signer) -> "Verifier":
        return cls(signer.role, [signer.private.public_key()])

    def __bool__(self) -> bool:
        return bool(self.keys)

    def describe(self) -> list[str]:
        return sorted(self.keys)

    def verify(self, message: Any, *, window_s: float = DEFAULT_WINDOW_S, guard: "ReplayGuard | None" = None,
               expect: Mapping[str, Any] | None = None, now: float | None = None) -> str:
        """Check ``message``'s auth block; returns the signer's key id. ``expect``: fields the
        message must carry with these values (the target: robot, executor)."""
        if not isinstance(message, dict):
            raise AuthError("malformed", f"expected a JSON object, got {type(message).__name__}")
        auth = message.get("auth")
        if auth is None:
            raise AuthError("unauthenticated", f"no credential: this needs a message signed by the {self.role}'s key "
                                               "(an 'auth' block, see docs/service.md)")
        if not isinstance(auth, dict) or auth.get("scheme") != SCHEME:
            raise AuthError("malformed", f"auth: expected an object with scheme '{SCHEME}'")
        kid, sig, issued, nonce = auth.get("key_id"), auth.get("signature"), auth.get("issued_at"), auth.get("nonce")
        if (not isinstance(kid, str) or not isinstance(sig, str) or not isinstance(nonce, str) or len(nonce) > 64
                or not isinstance(issued, (int, float)) or isinstance(issued, bool)):
            raise AuthError("malformed", "auth: key_id, signature, nonce (strings) and issued_at (unix s) required")
        key = self.keys.get(kid)
        if key is None:
            raise AuthError("unknown_key", f"key {kid[:16]!r} is not a trusted {self.role} key "
                                           f"(trusted: {', '.join(self.describe()) or 'none'})")
        body = dict(message)
        body["auth"] = {k: v for k, v in auth.items() if k != "signature"}
        try:
            signature = base64.b64decode(sig, validate=True)
            key.verify(signature, canonical(body))
        except Exception:  # InvalidSignature, binascii.Error, not canonical JSON
            raise AuthError("bad_signature", f"signature of {self.role} key {kid} does not match: tampered or forged")
        now = time.time() if now is None else now
        if abs(now - float(issued)) > window_s:
            raise AuthError("stale", f"issued {now - float(issued):+.1f} s from now; accepted within +-{window_s:g} s "
                                     "(check the clocks)")
        for name, value in (expect or {}).items():
            if message.get(name) != value:
                raise AuthError("wrong_target", f"{name}: signed for {message.get(name)!r}, this is {value!r}")
        if guard is not None:
            guard.claim(kid, nonce, float(issued))
        return kid


def claimed_key_id(message: Any) -> str:
    """The key id a message claims to be signed with (unverified: for audit records), or
    ``anonymous``."""
    auth = message.get("auth") if isinstance(message, dict) else None
    kid = auth.get("key_id") if isinstance(auth, dict) else None
    return kid[:16] if isinstance(kid, str) else "anonymous"


class AuditThrottle:
    """At most ``per_second`` audit records a second, so a flood of refused messages cannot
    fill a disk or a terminal; :meth:`admit` also returns how many the last full second held
    back (to be written as one line)."""

    def __init__(self, per_second: int) -> None:
        self.per_second = int(per_second)
        self._start, self._n = 0.0, 0

    def admit(self) -> tuple[bool, int]:
        now = time.monotonic()
        held_back = 0
        if now - self._start > 1.0:
            held_back = max(0, self._n - self.per_second)
            self._start, self._n = now, 0
        self._n += 1
        return self._n <= self.per_second, held_back


class ReplayGuard:
    """Nonces seen within the time window; a nonce seen twice is a replay. Only messages whose
    signature verified reach it, so its size is bounded by what the trusted keys send."""

    def __init__(self, window_s: float = DEFAULT_WINDOW_S, max_entries: int = 100_000) -> None:
        self.window_s = float(window_s)
        self.max_entries = int(max_entries)
        self._seen: dict[tuple[str, str], float] = {}
        self._lock = threading.Lock()

    def claim(self, key_id: str, nonce: str, issued_at: float) -> None:
        now = time.time()
        with self._lock:
            if len(self._seen) >= self.max_entries:
                cutoff = now - 2 * self.window_s
                self._seen = {k: t for k, t in self._seen.items() if t >= cutoff}
                if len(self._seen) >= self.max_entries:
                    raise AuthError("replay", "too many recent commands to track; wait and retry")
            if (key_id, nonce) in self._seen:
                raise AuthError("replay", f"nonce {nonce[:16]} of key {key_id} was already used: a replayed message")
            self._seen[(key_id, nonce)] = issued_at


# -- key files -------------------------------------------------------------------------------------
@dataclass
class Credentials:
    """What one process holds: its own signer (operator or executor) and the keys it trusts."""

    operator: Signer | None = None          # the operator client's own key
    executor: Signer | None = None          # the executor's own key
    trusted_operators: Verifier = field(default_factory=lambda: Verifier("operator"))
    trusted_executors: Verifier = field(default_factory=lambda: Verifier("executor"))


def keys_dir_file(keys_dir: str | None, name: str, env: Mapping[str, str] | None = None) -> str | None:
    """``name`` in ``keys_dir`` (else ``$CRP_KEYS_DIR``) when it exists there, else None."""
    env = os.environ if env is None else env
    directory = keys_dir or env.get(KEYS_DIR_ENV)
    path = Path(directory) / name if directory else None
    return str(path) if path is not None and path.is_file() else None


def _env_path(env: Mapping[str, str], name: str) -> str | None:
    return keys_dir_file(None, name, env)


def load_credentials(*, keys_dir: str | None = None, operator_key: str | None = None,
                     executor_key: str | None = None, operator_pub: list[str] | None = None,
                     executor_pub: list[str] | None = None, env: Mapping[str, str] | None = None) -> Credentials:
    """Flags first, then the files of ``$CRP_KEYS_DIR`` (``operator.key``, ``operator.pub``,
    ``executor.key``, ``executor.pub``); what is absent stays empty."""
    env = dict(os.environ if env is None else env)
    if keys_dir:
        if not Path(keys_dir).is_dir():
            raise RequestError(f"--keys-dir {keys_dir}: no such directory (make one with `crp keys init DIR`)")
        env[KEYS_DIR_ENV] = keys_dir
    creds = Credentials()
    path = operator_key or _env_path(env, "operator.key")
    if path:
        creds.operator = Signer.from_file(path, "operator")
    path = executor_key or _env_path(env, "executor.key")
    if path:
        creds.executor = Signer.from_file(path, "executor")
    pubs = operator_pub or ([p] if (p := _env_path(env, "operator.pub")) else [])
    creds.trusted_operators = Verifier.from_files("operator", pubs)
    pubs = executor_pub or ([p] if (p := _env_path(env, "executor.pub")) else [])
    creds.trusted_executors = Verifier.from_files("executor", pubs)
    return creds


def init_keys(directory: str | Path, *, force: bool = False) -> dict[str, str]:
    """Write a fresh key set: ``operator.key/.pub``, ``executor.key/.pub`` (Ed25519, PEM) and
    ``trajectory.key`` (64 hex characters, HMAC). Private files are 0600. Refuses to overwrite."""
    from planner.fileio import atomic_write_bytes

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    names = ["operator.key", "operator.pub", "executor.key", "executor.pub", "trajectory.key"]
    existing = [n for n in names if (directory / n).exists()]
    if existing and not force:
        raise RequestError(f"{directory}: {', '.join(existing)} already exist (give --force to replace them)")
    out = {}
    for role in ROLES:
        signer = Signer.generate(role)
        atomic_write_bytes(directory / f"{role}.key", signer.private_pem(), mode=0o600)
        atomic_write_bytes(directory / f"{role}.pub", signer.public_pem())
        out[role] = signer.key_id
    atomic_write_bytes(directory / "trajectory.key", (secrets.token_hex(32) + "\n").encode(), mode=0o600)
    from planner.security import key_id, load_key

    out["trajectory"] = key_id(load_key(str(directory / "trajectory.key")))
    return out


@dataclass
class KeySet:
    """A key set on disk (``crp keys init``) and what each role loads from it: for tests,
    benchmarks and loopback rehearsals."""

    directory: str
    trajectory_key: bytes
    operator: Credentials      # the operator client: its own key, the executor's public key

    @property
    def trajectory_hex(self) -> str:
        return self.trajectory_key.hex()


def throwaway_keys(directory: str | Path | None = None) -> KeySet:
    """A fresh key set in ``directory`` (default: a new temporary folder)."""
    import tempfile

    from planner.security import load_key

    directory = str(directory or tempfile.mkdtemp(prefix="crp-keys-"))
    init_keys(directory, force=True)
    d = Path(directory)
    operator = Credentials(operator=Signer.from_file(d / "operator.key", "operator"),
                           trusted_executors=Verifier.from_files("executor", [d / "executor.pub"]))
    return KeySet(directory, load_key(str(d / "trajectory.key")), operator)
