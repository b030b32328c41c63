"""Signed messages: who may command motion, and whose events a client may believe.

A message's envelope says who sent it (``src``), but any process on the bus can write any ``src``.
Authority therefore comes from Ed25519 signatures (``cryptography``): the grasp planner signs each
trajectory and heartbeat with its private key, the robot bridge verifies them with the planner's
public key from its configuration; the bridge signs its events and ``handover`` verifies them.

A :class:`Signature` rides in the message body (a ``signature`` field) and covers
:func:`signed_bytes`: a domain tag, the message's schema and version, the signature's key id, its
own random id, signing time ``t_ns`` and ``valid_until_ns``, and the canonical bytes of the body
without the signature (:func:`canonical_bytes`: msgpack with map keys sorted, arrays as
``{dtype, shape, data}``). A :class:`Verifier` refuses, each with its ``SIGNATURE_*`` code, a
signature that is missing, malformed, by a key it does not trust, wrong, not yet valid (signed in the
future beyond ``max_skew_s``), expired, valid for longer than ``max_validity_s``, or whose id was used
already (replay: a signed command is carried out at most once; ids are remembered until their
``valid_until``, at most ``capacity`` of them).

Key files are PEM (PKCS#8 private, SubjectPublicKeyInfo public; ``openssl genpkey -algorithm
ed25519`` makes the same); a private key file must not be readable by group or others.
"""

from __future__ import annotations

import hashlib
import heapq
import os
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import msgpack
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey
from pydantic import ConfigDict, Field

from shared.errors import CodedError, DefaultCodedError, ErrorCode
from shared.messages import WireModel, new_id

#: What every signed byte string starts with, so that no other protocol's signature can be replayed here.
SIGNATURE_DOMAIN = "aft-handover/signature/v1"
#: Length of an Ed25519 signature, bytes.
ED25519_SIGNATURE_BYTES = 64


class Signature(WireModel):
    """An Ed25519 signature of a message (see the module docstring for what it covers).

    ``key_id``: :func:`key_id` of the signing key; ``id``: random, unique per signature;
    ``t_ns``/``valid_until_ns``: unix ns, when it was made and until when it may be accepted;
    ``request_id``: the envelope id of the request the message answers (``""``: sent on the signer's
    own initiative), so that an answer cannot be passed off as a command."""

    SCHEMA: ClassVar[str] = "aft.Signature"
    model_config = ConfigDict(ser_json_bytes="base64", val_json_bytes="base64")  # JSON dumps (events as JSON)
    key_id: str = Field(min_length=1, max_length=64)
    id: str = Field(min_length=1, max_length=64)
    t_ns: int = Field(ge=0, lt=2**63)
    valid_until_ns: int = Field(ge=0, lt=2**63)
    sig: bytes = Field(max_length=4 * ED25519_SIGNATURE_BYTES)
    request_id: str = Field(default="", max_length=64)


class SignatureError(CodedError):
    """A signature was refused; ``code`` (a ``SIGNATURE_*`` :class:`~shared.errors.ErrorCode`) says why."""


def check_answers(signature: Signature, request_id: str) -> None:
    """Raise :class:`SignatureError` unless ``signature`` was made as the answer to the request
    ``request_id`` (an envelope id; ids are bound at most 64 characters long)."""
    if signature.request_id != request_id[:64]:
        raise SignatureError(ErrorCode.SIGNATURE_WRONG_REQUEST, f"signed as the answer to request "
                             f"{signature.request_id[:32]!r}, not to this one")


class KeyFileError(DefaultCodedError, RuntimeError):
    """A key file is missing, unreadable, not an Ed25519 key, or a private key others may read."""

    default_code = ErrorCode.FAILED_PRECONDITION


M = TypeVar("M", bound=WireModel)


# --------------------------------------------------------------------------------------------------
# what is signed
# --------------------------------------------------------------------------------------------------


def _sorted(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _sorted(value[k]) for k in sorted(value)}
    if isinstance(value, list | tuple):
        return [_sorted(v) for v in value]
    return value


def canonical_bytes(model: WireModel) -> bytes:
    """The body of ``model`` without its ``signature``, as msgpack with every map's keys sorted.

    Two validated copies of a message (the sender's and the receiver's, decoded from the wire) give
    the same bytes: fields are dumped by the model, arrays as ``{dtype, shape, data}`` in the byte
    order the field declares."""
    body = model.model_dump(mode="python", exclude={"signature"})
    return msgpack.packb(_sorted(body), use_bin_type=True)


def signed_bytes(model: WireModel, key_id: str, signature_id: str, t_ns: int, valid_until_ns: int,
                 request_id: str = "") -> bytes:
    """What a signature of ``model`` signs: domain, schema, version, key id, id, times, request, body."""
    head = [SIGNATURE_DOMAIN, model.SCHEMA, model.VERSION, key_id, signature_id, t_ns, valid_until_ns, request_id]
    return msgpack.packb(head, use_bin_type=True) + canonical_bytes(model)


def key_id(public_key: Ed25519PublicKey) -> str:
    """A short fingerprint of a public key: the first 16 hex digits of the SHA-256 of its raw bytes."""
    raw = public_key.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
    return hashlib.sha256(raw).hexdigest()[:16]


# --------------------------------------------------------------------------------------------------
# signing and verifying
# --------------------------------------------------------------------------------------------------


class Signer:
    """Signs messages with one private key."""

    def __init__(self, private_key: Ed25519PrivateKey) -> None:
        self._key = private_key
        self.public_key = private_key.public_key()
        self.key_id = key_id(self.public_key)

    @classmethod
    def generate(cls) -> Signer:
        return cls(Ed25519PrivateKey.generate())

    @classmethod
    def from_file(cls, path: Path | str) -> Signer:
        return cls(load_private_key(path))

    def sign(self, model: WireModel, *, valid_for_s: float | None = None, valid_until_ns: int | None = None,
             now_ns: int | None = None, request_id: str = "") -> Signature:
        """A signature of ``model`` valid until ``valid_until_ns`` (or ``valid_for_s`` from now), as the
        answer to the request ``request_id`` if given."""
        now_ns = time.time_ns() if now_ns is None else now_ns
        if valid_until_ns is None:
            if valid_for_s is None:
                raise ValueError("give valid_for_s or valid_until_ns")
            valid_until_ns = now_ns + int(valid_for_s * 1e9)
        signature_id = new_id()
        sig = self._key.sign(signed_bytes(model, self.key_id, signature_id, now_ns, valid_until_ns, request_id))
        return Signature(key_id=self.key_id, id=signature_id, t_ns=now_ns, valid_until_ns=valid_until_ns, sig=sig,
                         request_id=request_id)

    def signed(self, model: M, **when: Any) -> M:
        """A copy of ``model`` carrying its signature (``model`` needs a ``signature`` field)."""
        return model.model_copy(update={"signature": self.sign(model, **when)})


class ReplayGuard:
    """Signature ids seen, each remembered until it expires; at most ``capacity`` at once."""

    def __init__(self, capacity: int = 65_536) -> None:
        self.capacity = capacity
        self._seen: set[tuple[str, str]] = set()
        self._expiry: list[tuple[int, tuple[str, str]]] = []

    def __len__(self) -> int:
        return len(self._seen)

    def _forget_expired(self, now_ns: int) -> None:
        while self._expiry and self._expiry[0][0] < now_ns:
            self._seen.discard(heapq.heappop(self._expiry)[1])

    def check(self, ident: tuple[str, str], now_ns: int) -> None:
        """Raise :class:`SignatureError` if ``ident`` was used, or no room is left to record it."""
        self._forget_expired(now_ns)
        if ident in self._seen:
            raise SignatureError(ErrorCode.SIGNATURE_REPLAYED, f"signature {ident[1]} was already used")
        if len(self._seen) >= self.capacity:
            raise SignatureError(ErrorCode.SIGNATURE_REPLAY_CACHE_FULL,
                                 f"{self.capacity} signatures are still valid; refusing more until some expire")

    def admit(self, ident: tuple[str, str], forget_after_ns: int, now_ns: int) -> None:
        """Record ``ident`` until ``forget_after_ns``; raises as :meth:`check` does."""
        self.check(ident, now_ns)
        self._seen.add(ident)
        heapq.heappush(self._expiry, (forget_after_ns, ident))


class Verifier:
    """Verifies signatures by the trusted ``public_keys`` (none: every message is refused).

    ``max_skew_s``: how far in the future a signing time may lie (clocks of two hosts);
    ``max_validity_s``: the longest ``valid_until - t`` accepted (bounds the replay memory)."""

    def __init__(self, public_keys: Iterable[Ed25519PublicKey] = (), *, max_skew_s: float = 2.0,
                 max_validity_s: float = 660.0, capacity: int = 65_536) -> None:
        self.keys = {key_id(k): k for k in public_keys}
        self.max_skew_ns = int(max_skew_s * 1e9)
        self.max_validity_ns = int(max_validity_s * 1e9)
        self.replay = ReplayGuard(capacity)

    @classmethod
    def from_files(cls, paths: Iterable[Path | str], **options: Any) -> Verifier:
        return cls([load_public_key(p) for p in paths], **options)

    def verify(self, model: WireModel, now_ns: int | None = None, *, use: bool = True,
               answers: str | None = None) -> Signature:
        """Check ``model.signature`` (made as the answer to the request id ``answers``, if given) and
        (``use``) record it as used; returns it, or raises :class:`SignatureError`. ``use=False``
        checks only: a command refused for another reason is not used up, and :meth:`use` records it
        once it is carried out. The replay memory only ever takes verified signatures."""
        now_ns = time.time_ns() if now_ns is None else now_ns
        if not self.keys:
            raise SignatureError(ErrorCode.SIGNATURE_NO_TRUSTED_KEY, "no trusted public key is configured")
        sig = getattr(model, "signature", None)
        if sig is None:
            raise SignatureError(ErrorCode.SIGNATURE_MISSING, f"{model.SCHEMA} is not signed")
        if not isinstance(sig, Signature) or len(sig.sig) != ED25519_SIGNATURE_BYTES:
            raise SignatureError(ErrorCode.SIGNATURE_MALFORMED,
                                 f"an Ed25519 signature has {ED25519_SIGNATURE_BYTES} bytes")
        public_key = self.keys.get(sig.key_id)
        if public_key is None:
            raise SignatureError(ErrorCode.SIGNATURE_UNKNOWN_KEY,
                                 f"signed by key {sig.key_id[:16]!r}, which is not trusted")
        if sig.t_ns > now_ns + self.max_skew_ns:
            raise SignatureError(ErrorCode.SIGNATURE_NOT_YET_VALID,
                                 f"signed {(sig.t_ns - now_ns) / 1e9:.3f} s in the future")
        if now_ns > sig.valid_until_ns:
            raise SignatureError(ErrorCode.SIGNATURE_EXPIRED,
                                 f"expired {(now_ns - sig.valid_until_ns) / 1e9:.3f} s ago")
        if sig.valid_until_ns - sig.t_ns > self.max_validity_ns:
            raise SignatureError(ErrorCode.SIGNATURE_VALID_TOO_LONG,
                                 f"valid for {(sig.valid_until_ns - sig.t_ns) / 1e9:.0f} s, "
                                 f"at most {self.max_validity_ns / 1e9:.0f} s is accepted")
        try:
            public_key.verify(sig.sig, signed_bytes(model, sig.key_id, sig.id, sig.t_ns, sig.valid_until_ns,
                                                    sig.request_id))
        except InvalidSignature:
            raise SignatureError(ErrorCode.SIGNATURE_INVALID, "the signature does not match the message") from None
        if answers is not None:
            check_answers(sig, answers)
        if use:
            self.use(sig, now_ns)
        else:
            self.replay.check((sig.key_id, sig.id), now_ns)
        return sig

    def use(self, signature: Signature, now_ns: int | None = None) -> None:
        """Record a verified ``signature`` as used (see :meth:`verify`)."""
        now_ns = time.time_ns() if now_ns is None else now_ns
        self.replay.admit((signature.key_id, signature.id), signature.valid_until_ns, now_ns)


# --------------------------------------------------------------------------------------------------
# key files
# --------------------------------------------------------------------------------------------------


def write_keypair(directory: Path | str, name: str) -> tuple[Path, Path]:
    """A new Ed25519 key pair in ``directory``: ``<name>.key`` (private, mode 0600) and ``<name>.pub``."""
    directory = Path(directory)
    directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    private_key = Ed25519PrivateKey.generate()
    key_path, pub_path = directory / f"{name}.key", directory / f"{name}.pub"
    pem = private_key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                    serialization.NoEncryption())
    key_path.unlink(missing_ok=True)  # created anew so that the mode below holds from the first byte
    fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(pem)
    pub_path.write_bytes(private_key.public_key().public_bytes(serialization.Encoding.PEM,
                                                               serialization.PublicFormat.SubjectPublicKeyInfo))
    return key_path, pub_path


def _read(path: Path | str, what: str) -> bytes:
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise KeyFileError(f"cannot read the {what} {path}: {exc.strerror}") from None
    if len(data) > 16_384:
        raise KeyFileError(f"{path} is {len(data)} bytes: not an Ed25519 {what}")
    return data


def load_private_key(path: Path | str) -> Ed25519PrivateKey:
    """The Ed25519 private key in the PEM file ``path``; refused if group or others may read it."""
    data = _read(path, "private key")
    mode = Path(path).stat().st_mode
    if mode & 0o077:
        raise KeyFileError(f"the private key {path} is accessible by others (mode {mode & 0o777:o}); "
                           f"chmod 600 {path}")
    try:
        key = serialization.load_pem_private_key(data, password=None)
    except (ValueError, TypeError) as exc:
        raise KeyFileError(f"{path} is not an unencrypted PEM private key: {exc}") from None
    if not isinstance(key, Ed25519PrivateKey):
        raise KeyFileError(f"{path} holds a {type(key).__name__}, not an Ed25519 key")
    return key


def load_public_key(path: Path | str) -> Ed25519PublicKey:
    """The Ed25519 public key in the PEM file ``path``."""
    data = _read(path, "public key")
    try:
        key = serialization.load_pem_public_key(data)
    except (ValueError, TypeError) as exc:
        raise KeyFileError(f"{path} is not a PEM public key: {exc}") from None
    if not isinstance(key, Ed25519PublicKey):
        raise KeyFileError(f"{path} holds a {type(key).__name__}, not an Ed25519 key")
    return key
