"""Authenticated trajectories: an HMAC-SHA256 signed envelope that the executor checks before it
plays anything.

The envelope (``crp-signed-trajectory/1``) carries the trajectory with an id, the time it was
issued (for staleness), its SHA-256 content checksum and ``signature`` = HMAC-SHA256(key,
canonical JSON of the whole envelope except ``signature``). Canonical JSON = sorted keys, no
spaces, no NaN. The key is shared by the planning service (signs) and the executor (verifies):
from ``--key-file``, the ``CRP_TRAJECTORY_KEY_FILE`` environment variable (a file) or
``CRP_TRAJECTORY_KEY`` (the key itself). A key is 64 hex characters (``openssl rand -hex 32``) or
any text of at least 16 bytes.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import re
import time
import uuid
from pathlib import Path
from typing import Any, Mapping

from planner.errors import RequestError
from planner.trajectory import checksum_of

ENVELOPE_FORMAT = "crp-signed-trajectory/1"
KEY_ENV = "CRP_TRAJECTORY_KEY"
KEY_FILE_ENV = "CRP_TRAJECTORY_KEY_FILE"
MIN_KEY_BYTES = 16


class SecurityError(Exception):
    """A trajectory failed authentication. ``reason`` is ``unsigned``, ``bad_signature``,
    ``checksum_mismatch`` or ``malformed``."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


def parse_key(text: str | bytes, where: str) -> bytes:
    """Key material -> bytes: hex when it looks like hex, else the raw bytes; >= 16 bytes."""
    raw = text.encode("utf-8") if isinstance(text, str) else bytes(text)
    stripped = raw.strip()
    if (re.fullmatch(rb"[0-9a-fA-F]+", stripped or b"x") and len(stripped) % 2 == 0
            and len(stripped) >= 2 * MIN_KEY_BYTES):
        key = bytes.fromhex(stripped.decode("ascii"))
    else:
        key = stripped
    if len(key) < MIN_KEY_BYTES:
        raise RequestError(f"{where}: key has {len(key)} bytes, expected at least {MIN_KEY_BYTES} "
                           "(generate one with `openssl rand -hex 32`)")
    return key


def load_key(key_file: str | None = None, env: Mapping[str, str] | None = None) -> bytes | None:
    """The trajectory key from a file, ``$CRP_TRAJECTORY_KEY_FILE`` or ``$CRP_TRAJECTORY_KEY``
    (first found), or None when none is configured."""
    env = os.environ if env is None else env
    path = key_file or env.get(KEY_FILE_ENV)
    if path:
        try:
            return parse_key(Path(path).read_bytes(), f"key file {path}")
        except OSError as exc:
            raise RequestError(f"key file {path}: cannot read ({exc.strerror})") from None
    if env.get(KEY_ENV):
        return parse_key(env[KEY_ENV], f"${KEY_ENV}")
    return None


def key_id(key: bytes) -> str:
    """A short public fingerprint of the key (never the key): which key signed what."""
    return hashlib.sha256(b"crp-key-id:" + key).hexdigest()[:16]


def canonical(data: Any) -> bytes:
    return json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=False).encode("utf-8")


def _mac(key: bytes, envelope: Mapping[str, Any]) -> str:
    body = {k: v for k, v in envelope.items() if k != "signature"}
    return hmac.new(key, canonical(body), hashlib.sha256).hexdigest()


def make_envelope(trajectory: Mapping[str, Any], key: bytes | None, *, traj_id: str | None = None,
                  issued_at: float | None = None, executor: str | None = None) -> dict:
    """Wrap a trajectory dict (``Trajectory.to_dict()``) into an envelope; signed when a key is
    given, else unsigned (executors refuse it, and say so). ``executor``: the one executor id that
    may play it (None: any executor of the robot); it is part of what the signature covers."""
    content = dict(trajectory)
    checksum = checksum_of(content)
    content["checksum"] = checksum
    envelope = {"format": ENVELOPE_FORMAT, "id": traj_id or uuid.uuid4().hex, "robot": content.get("robot"),
                "issued_at": time.time() if issued_at is None else float(issued_at), "checksum": checksum,
                "trajectory": content}
    if executor is not None:
        envelope["executor"] = executor
    if key is not None:
        envelope["key_id"] = key_id(key)
        envelope["signature"] = _mac(key, envelope)
    return envelope


def verify_envelope(envelope: Any, key: bytes) -> dict:
    """Check format, signature and checksum; return the trajectory dict. Raises SecurityError
    whose message says what is wrong (never which bytes the right signature has)."""
    if not isinstance(envelope, dict) or envelope.get("format") != ENVELOPE_FORMAT:
        got = envelope.get("format") if isinstance(envelope, dict) else type(envelope).__name__
        raise SecurityError("malformed", f"envelope: format is {got!r}, expected '{ENVELOPE_FORMAT}'")
    for name, kind in (("id", str), ("issued_at", (int, float)), ("checksum", str), ("trajectory", dict)):
        if not isinstance(envelope.get(name), kind) or isinstance(envelope.get(name), bool):
            raise SecurityError("malformed", f"envelope: field '{name}' missing or of the wrong type")
    if "executor" in envelope and not isinstance(envelope["executor"], str):
        raise SecurityError("malformed", "envelope: field 'executor' must be an executor id (string)")
    signature = envelope.get("signature")
    if not signature:
        raise SecurityError("unsigned", f"trajectory {envelope['id']}: unsigned; this executor only plays "
                                        "trajectories signed with its key (HMAC-SHA256)")
    if not isinstance(signature, str):
        raise SecurityError("malformed", "envelope: signature must be a hex string")
    try:
        expected = _mac(key, envelope)
    except (TypeError, ValueError) as exc:
        raise SecurityError("malformed", f"envelope: not canonical JSON ({exc})") from None
    if not hmac.compare_digest(expected, signature):
        kid = envelope.get("key_id")
        hint = f" (signed with key {kid}, this executor has {key_id(key)})" if kid and kid != key_id(key) else ""
        raise SecurityError("bad_signature", f"trajectory {envelope['id']}: signature does not match: tampered "
                                             f"or signed with another key{hint}")
    traj = envelope["trajectory"]
    actual = checksum_of(traj)
    if actual != envelope["checksum"] or traj.get("checksum", actual) != actual:
        raise SecurityError("checksum_mismatch", f"trajectory {envelope['id']}: content checksum {actual[:12]} "
                                                 f"differs from the signed {envelope['checksum'][:12]}")
    return traj
