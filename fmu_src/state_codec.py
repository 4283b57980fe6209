"""Versioned, validated, deterministic and pickle-free codec of FMU states.

A serialized FMU state is::

    MAGIC (8 bytes, b"SACFMUST")
    format version (uint16, big endian)
    length of the model identifier (uint16) + model identifier (UTF-8)
    length of the interface fingerprint (uint16) + fingerprint (ASCII hex)
    length of the payload (uint64) + payload (canonical JSON, UTF-8)
    SHA-256 of everything above (32 bytes)

The payload is a canonical JSON document (sorted keys, no spaces, ASCII) of a
tagged tree, so the same state always gives the same bytes:

- ``float``: ``{"t": "f", "v": float.hex()}`` (bit exact, also inf); a NaN as
  ``{"t": "F", "v": <16 hex digits of its IEEE 754 bits>}`` (``float.hex``
  writes every NaN as ``nan``, losing its sign and payload)
- ``int`` (any size): ``{"t": "i", "v": "<decimal digits>"}``
- ``bool``, ``None``, ``str``: ``{"t": "b" | "n" | "s", ...}``
- ``numpy.ndarray``: dtype string + shape + base64 of the C-ordered raw bytes
- numpy scalars (``np.float64``, ``np.int64``, ``np.bool_`` ...): dtype + raw bytes
- ``dict`` (string keys), ``list``, ``tuple``: nested.

Object arrays, non-string dict keys and any other type are refused
(:class:`StateCodecError`, a :class:`ValueError`), on encoding and on decoding.
"""
from __future__ import annotations

import base64
import hashlib
import json
import math
import re
import struct
from typing import Any

import numpy as np

#: First bytes of every serialized state of a sac-fmu FMU.
MAGIC = b"SACFMUST"
#: Version of the byte layout written by :func:`encode_state`.
FORMAT_VERSION = 1
_DIGEST = 32
#: Largest accepted array (elements), against absurd sizes in foreign bytes.
_MAX_ELEMENTS = 1 << 28
_INT_RE = re.compile(r"-?[0-9]+")  # ASCII digits only (str.isdigit accepts '\u00b2')
_BITS_RE = re.compile(r"[0-9a-f]{16}")  # IEEE 754 binary64, big-endian
_DTYPE_RE = re.compile(r"[<>|=][biufc][0-9]{1,2}")  # numpy dtype.str, e.g. '<f8', '|b1'


class StateCodecError(ValueError):
    """Bytes or objects that are not a valid state of the expected FMU."""


def _enc(obj: Any, path: str) -> Any:
    # bool before int (bool is an int subclass); numpy scalars before floats
    if obj is None:
        return {"t": "n"}
    if isinstance(obj, (bool,)):
        return {"t": "b", "v": bool(obj)}
    if isinstance(obj, np.generic):
        arr = np.asarray(obj)
        if arr.dtype.hasobject:
            raise StateCodecError(f"state entry {path}: object dtype is not serializable")
        return {"t": "g", "d": arr.dtype.str,
                "v": base64.b64encode(arr.tobytes()).decode("ascii")}
    if isinstance(obj, int):
        return {"t": "i", "v": str(int(obj))}
    if isinstance(obj, float):
        if math.isnan(obj):
            # float.hex() writes every NaN as 'nan': keep sign and payload as raw bits
            return {"t": "F", "v": struct.pack(">d", obj).hex()}
        return {"t": "f", "v": float(obj).hex()}
    if isinstance(obj, str):
        return {"t": "s", "v": obj}
    if isinstance(obj, np.ndarray):
        if obj.dtype.hasobject or obj.dtype.fields is not None:
            raise StateCodecError(
                f"state entry {path}: array dtype {obj.dtype} is not serializable "
                "(expected a plain numeric or boolean dtype)")
        data = np.ascontiguousarray(obj).tobytes()
        return {"t": "a", "d": obj.dtype.str, "s": [int(n) for n in obj.shape],
                "v": base64.b64encode(data).decode("ascii")}
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            if not isinstance(k, str):
                raise StateCodecError(
                    f"state entry {path}: dict key {k!r} is a {type(k).__name__}, expected str")
            out[k] = _enc(v, f"{path}.{k}")
        return {"t": "d", "v": out}
    if isinstance(obj, (list, tuple)):
        return {"t": "l" if isinstance(obj, list) else "u",
                "v": [_enc(v, f"{path}[{i}]") for i, v in enumerate(obj)]}
    raise StateCodecError(
        f"state entry {path}: type {type(obj).__name__} is not serializable")


def _dtype(text: Any, path: str) -> np.dtype:
    if not isinstance(text, str):
        raise StateCodecError(f"state entry {path}: dtype must be a string, got {text!r}")
    # only what the encoder writes (numpy's dtype.str of a plain numeric or boolean
    # dtype): np.dtype() itself parses other text with ast and can raise anything
    if not _DTYPE_RE.fullmatch(text):
        raise StateCodecError(f"state entry {path}: invalid dtype {text!r:.40}")
    try:
        dt = np.dtype(text)
    except (TypeError, ValueError) as exc:
        raise StateCodecError(f"state entry {path}: invalid dtype {text!r}") from exc
    if dt.hasobject or dt.fields is not None or dt.kind not in "biufc":
        raise StateCodecError(f"state entry {path}: dtype {text!r} is not allowed")
    return dt


def _b64(text: Any, path: str) -> bytes:
    if not isinstance(text, str):
        raise StateCodecError(f"state entry {path}: data must be base64 text")
    try:
        return base64.b64decode(text.encode("ascii"), validate=True)
    except (ValueError, UnicodeEncodeError) as exc:
        raise StateCodecError(f"state entry {path}: invalid base64 data") from exc


def _dec(node: Any, path: str) -> Any:
    if not isinstance(node, dict) or "t" not in node:
        raise StateCodecError(f"state entry {path}: malformed node {node!r:.80}")
    tag = node["t"]
    val = node.get("v")
    if tag == "n":
        return None
    if tag == "b":
        if not isinstance(val, bool):
            raise StateCodecError(f"state entry {path}: expected a boolean, got {val!r:.40}")
        return val
    if tag == "i":
        if not isinstance(val, str) or not _INT_RE.fullmatch(val):
            raise StateCodecError(f"state entry {path}: expected decimal digits, got {val!r:.40}")
        try:
            return int(val)
        except ValueError as exc:  # more digits than sys.get_int_max_str_digits()
            raise StateCodecError(f"state entry {path}: integer too long") from exc
    if tag == "f":
        try:
            return float.fromhex(val)
        except (TypeError, ValueError) as exc:
            raise StateCodecError(f"state entry {path}: invalid float {val!r:.40}") from exc
    if tag == "F":
        if not isinstance(val, str) or not _BITS_RE.fullmatch(val):
            raise StateCodecError(f"state entry {path}: expected 16 hex digits, got {val!r:.40}")
        return struct.unpack(">d", bytes.fromhex(val))[0]
    if tag == "s":
        if not isinstance(val, str):
            raise StateCodecError(f"state entry {path}: expected a string")
        return val
    if tag == "g":
        dt = _dtype(node.get("d"), path)
        raw = _b64(val, path)
        if len(raw) != dt.itemsize:
            raise StateCodecError(
                f"state entry {path}: {len(raw)} bytes for a {dt} scalar, expected {dt.itemsize}")
        return np.frombuffer(raw, dtype=dt)[0].copy()
    if tag == "a":
        dt = _dtype(node.get("d"), path)
        shape = node.get("s")
        if not isinstance(shape, list) or not all(
                isinstance(n, int) and not isinstance(n, bool) and 0 <= n <= _MAX_ELEMENTS
                for n in shape) or len(shape) > 32:
            raise StateCodecError(f"state entry {path}: invalid shape {shape!r:.60}")
        count = math.prod(shape)  # Python ints: no int64 overflow or wrap-around
        if count > _MAX_ELEMENTS:
            raise StateCodecError(f"state entry {path}: array of {count} elements is too large")
        raw = _b64(val, path)
        if len(raw) != count * dt.itemsize:
            raise StateCodecError(
                f"state entry {path}: {len(raw)} bytes for shape {shape} of {dt}, "
                f"expected {count * dt.itemsize}")
        return np.frombuffer(raw, dtype=dt).reshape(shape).copy()
    if tag == "d":
        if not isinstance(val, dict):
            raise StateCodecError(f"state entry {path}: expected an object")
        return {k: _dec(v, f"{path}.{k}") for k, v in val.items()}
    if tag in ("l", "u"):
        if not isinstance(val, list):
            raise StateCodecError(f"state entry {path}: expected a list")
        items = [_dec(v, f"{path}[{i}]") for i, v in enumerate(val)]
        return items if tag == "l" else tuple(items)
    raise StateCodecError(f"state entry {path}: unknown tag {tag!r:.20}")


def _short(text: str) -> bytes:
    raw = text.encode("utf-8")
    if len(raw) > 0xFFFF:
        raise StateCodecError("identifier longer than 65535 bytes")
    return struct.pack(">H", len(raw)) + raw


def encode_state(state: dict, model_identifier: str, fingerprint: str) -> bytes:
    """Serialize a state dict to bytes, deterministically and bit exactly.

    Parameters
    ----------
    state : dict
        The state: string keys; values as listed in the module docstring.
    model_identifier : str
        FMI modelIdentifier of the FMU the state belongs to.
    fingerprint : str
        Fingerprint of the FMU interface (variables, build options); a state
        is only accepted by an FMU with the same fingerprint.

    Returns
    -------
    bytes
        The serialized state (same input, same bytes).

    Raises
    ------
    StateCodecError
        If the state holds a value that cannot be serialized.
    """
    if not isinstance(state, dict):
        raise StateCodecError(f"state must be a dict, got {type(state).__name__}")
    payload = json.dumps(_enc(state, "state"), sort_keys=True, separators=(",", ":"),
                         ensure_ascii=True, allow_nan=False).encode("ascii")
    body = (MAGIC + struct.pack(">H", FORMAT_VERSION) + _short(model_identifier)
            + _short(fingerprint) + struct.pack(">Q", len(payload)) + payload)
    return body + hashlib.sha256(body).digest()


def decode_state(data: bytes, model_identifier: str, fingerprint: str) -> dict:
    """Validate and deserialize bytes written by :func:`encode_state`.

    Parameters
    ----------
    data : bytes
        Serialized state.
    model_identifier : str
        Expected FMI modelIdentifier.
    fingerprint : str
        Expected interface fingerprint.

    Returns
    -------
    dict
        The state (fresh objects: arrays own their memory).

    Raises
    ------
    StateCodecError
        If the bytes are truncated, corrupted (checksum), of another format
        version, of another FMU or interface, or malformed.
    """
    data = bytes(data)
    min_len = len(MAGIC) + 2 + 2 + 2 + 8 + _DIGEST
    if len(data) < min_len:
        raise StateCodecError(f"state is {len(data)} bytes, expected at least {min_len}")
    if data[:len(MAGIC)] != MAGIC:
        raise StateCodecError(
            f"not a sac-fmu FMU state: magic {data[:len(MAGIC)]!r}, expected {MAGIC!r}")
    body, digest = data[:-_DIGEST], data[-_DIGEST:]
    if hashlib.sha256(body).digest() != digest:
        raise StateCodecError("FMU state checksum mismatch (corrupted bytes)")
    pos = len(MAGIC)
    (version,) = struct.unpack_from(">H", body, pos)
    pos += 2
    if version != FORMAT_VERSION:
        raise StateCodecError(
            f"FMU state format version {version}, expected {FORMAT_VERSION}")
    fields = []
    for _ in range(2):
        if pos + 2 > len(body):
            raise StateCodecError("truncated FMU state header")
        (n,) = struct.unpack_from(">H", body, pos)
        pos += 2
        if pos + n > len(body):
            raise StateCodecError("truncated FMU state header")
        try:
            fields.append(body[pos:pos + n].decode("utf-8"))
        except UnicodeDecodeError as exc:
            raise StateCodecError("FMU state header is not UTF-8") from exc
        pos += n
    mid, fp = fields
    if mid != model_identifier:
        raise StateCodecError(
            f"FMU state belongs to model {mid!r}, expected {model_identifier!r}")
    if fp != fingerprint:
        raise StateCodecError(
            f"FMU state has interface fingerprint {fp!r}, expected {fingerprint!r} "
            "(built with other variables or options)")
    if pos + 8 > len(body):
        raise StateCodecError("truncated FMU state header")
    (n,) = struct.unpack_from(">Q", body, pos)
    pos += 8
    if pos + n != len(body):
        raise StateCodecError(
            f"FMU state payload is {len(body) - pos} bytes, header says {n}")
    try:
        tree = json.loads(body[pos:].decode("ascii"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise StateCodecError("FMU state payload is not valid JSON") from exc
    try:
        state = _dec(tree, "state")
    except RecursionError as exc:
        raise StateCodecError("FMU state payload is nested too deeply") from exc
    if not isinstance(state, dict):
        raise StateCodecError("FMU state payload is not a dict")
    return state
