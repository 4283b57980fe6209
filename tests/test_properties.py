"""Property-based tests (hypothesis) of the identifier, the state codec and the controller state.

Every property is checked against an independent reference:

* :class:`controller.identification.DDSIdentifier` against weighted batch least
  squares, ``numpy.linalg.lstsq`` on the explicitly built weighted regression
  with the stabilised-forgetting prior of that module (the ridge rows
  ``I / sqrt(info_init)``), and its information matrix against the explicit sum
  ``S0 + sum_s lambda^(t-s) phi(s) phi(s)^T``;
* :mod:`fmu_src.state_codec` round trips against the original objects, bit by
  bit (``struct`` / ``tobytes``), and its byte output against a second
  encoding of the decoded state;
* fuzzed, truncated, bit-flipped and re-signed bytes against the documented
  error class :class:`~fmu_src.state_codec.StateCodecError` (nothing else may
  escape);
* :class:`controller.SupervisoryAdaptiveController` restored from
  ``get_state`` (directly and through the codec) against the instance that
  kept running.

All properties run with ``derandomize=True`` and no example database, so a
run is deterministic (same examples every time, on every machine).
"""
from __future__ import annotations

import copy
import hashlib
import json
import math
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from controller import ControllerParameters, SupervisoryAdaptiveController
from controller.identification import DDSIdentifier
from fmu_src.state_codec import MAGIC, StateCodecError, decode_state, encode_state
from plant_models import CMMPlant, PlantParameters


def _settings(n: int) -> settings:
    """Deterministic hypothesis settings: fixed examples, no database, no deadline."""
    return settings(max_examples=n, derandomize=True, database=None, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


# ============================================================== identifier
def _weighted_regression(y: np.ndarray, u: np.ndarray, k: int, lam: float, t: int,
                         info_init: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows sqrt(w_s) z_k(s), targets sqrt(w_s) y(s), s = 0..t, plus the prior rows.

    ``z_k(s) = [y(s-1), u(s-1), ..., y(s-k), u(s-k)]`` (zeros before sample 0),
    ``w_s = lam**(t-s)``; the prior adds ``I_2k / sqrt(info_init)`` with target 0.
    Returns the stacked matrix, the stacked target and the data-only matrix S_k.
    """
    rows = np.zeros((t + 1, 2 * k))
    for i in range(1, min(k, t) + 1):
        rows[i:, 2 * (i - 1)] = y[: t + 1 - i]
        rows[i:, 2 * (i - 1) + 1] = u[: t + 1 - i]
    w = np.sqrt(lam ** (t - np.arange(t + 1, dtype=float)))
    A = np.vstack([rows * w[:, None], np.eye(2 * k) / math.sqrt(info_init)])
    b = np.concatenate([y[: t + 1] * w, np.zeros(2 * k)])
    return A, b, A.T @ A


signal = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False, allow_subnormal=False)


@st.composite
def identifier_cases(draw):
    n_max = draw(st.integers(1, 6))
    lam = draw(st.one_of(st.just(1.0), st.floats(0.8, 1.0)))
    info_init = draw(st.sampled_from([1.0, 1e2, 1e4, 1e6]))
    T = draw(st.integers(1, 60))
    y = np.array(draw(st.lists(signal, min_size=T, max_size=T)))
    u = np.array(draw(st.lists(signal, min_size=T, max_size=T)))
    return n_max, lam, info_init, y, u


@_settings(60)
@given(identifier_cases())
def test_identifier_equals_weighted_batch_least_squares_with_prior(case):
    n_max, lam, info_init, y, u = case
    ident = DDSIdentifier(n_max=n_max, forgetting=lam, info_init=info_init)
    for yt, ut in zip(y, u):
        ident.update(float(yt), float(ut))
    assert ident.positive_definite
    for k in range(1, n_max + 1):
        t = ident.theta_time(k)
        assert t == len(y) - 1
        A, b, S_k = _weighted_regression(y, u, k, lam, t, info_init)
        th_ref, *_ = np.linalg.lstsq(A, b, rcond=None)
        # minimum of the weighted ridge objective; J_k adds the prior 1/info_init of y(t)
        J_ref = float(np.sum((b - A @ th_ref) ** 2)) + 1.0 / info_init
        a, bb = ident.theta(k)
        th = np.empty(2 * k)
        th[0::2], th[1::2] = -a, bb
        # error bound of a backward-stable solve: eps * cond(S_k) * |theta|
        cond = np.linalg.cond(S_k)
        tol = 1e-13 * cond * (np.linalg.norm(th_ref) + 1.0) + 1e-12
        assert np.linalg.norm(th - th_ref) <= tol, (k, th, th_ref, cond)
        scale = float(b @ b) + 1.0 / info_init
        assert abs(ident.loss(k) - J_ref) <= 1e-11 * scale + 1e-13 * cond * J_ref, (k, J_ref)


@_settings(40)
@given(identifier_cases())
def test_information_matrix_is_the_explicit_stabilised_sum(case):
    """S(t) = S0 + sum_s lam^(t-s) phi(s) phi(s)^T >= S0: PD with pivots >= 1/info_init."""
    n_max, lam, info_init, y, u = case
    ident = DDSIdentifier(n_max=n_max, forgetting=lam, info_init=info_init)
    p = 2 * n_max + 1
    S = np.eye(p) / info_init
    for t, (yt, ut) in enumerate(zip(y, u)):
        ident.update(float(yt), float(ut))
        phi = np.zeros(p)
        for i in range(1, n_max + 1):
            if t - i >= 0:
                phi[2 * (i - 1)] = y[t - i]
                phi[2 * (i - 1) + 1] = u[t - i]
        phi[-1] = y[t]
        S = lam * S + (1.0 - lam) * np.eye(p) / info_init + np.outer(phi, phi)
    scale = np.abs(S).max()
    np.testing.assert_allclose(ident.information, S, rtol=0, atol=1e-12 * scale)
    assert ident.positive_definite
    # S >= S0 implies every Schur complement (pivot) >= 1/info_init
    assert ident.min_pivot() >= (1.0 / info_init) * (1.0 - 1e-9) - 1e-15 * scale


# ============================================================ state codec
def _nan_bits(bits: int) -> float:
    return struct.unpack("<d", struct.pack("<Q", bits))[0]


#: Python floats the codec must keep bit for bit: finite values incl. -0.0 and
#: subnormals, +-inf and the canonical quiet NaN.
py_floats = st.one_of(
    st.floats(allow_nan=False, allow_infinity=True, allow_subnormal=True),
    st.sampled_from([0.0, -0.0, 5e-324, -5e-324, 2.2250738585072014e-308, 1.7976931348623157e308,
                     math.inf, -math.inf, math.nan]),
)

#: Array dtypes (native and non-native byte order, every kind the codec allows).
dtypes = st.sampled_from([
    "|b1", "|i1", "|u1", "<i2", ">i2", "<u2", "<i4", ">u4", "<i8", ">i8", "<u8",
    "<f2", ">f2", "<f4", ">f4", "<f8", ">f8", "<c8", ">c16", "<c16",
])


@st.composite
def arrays(draw):
    dt = np.dtype(draw(dtypes))
    shape = draw(hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=4))
    n = int(np.prod(shape)) if shape else 1
    # raw bytes: every bit pattern, incl. NaN payloads, signalling NaNs, subnormals
    raw = draw(st.binary(min_size=n * dt.itemsize, max_size=n * dt.itemsize))
    arr = np.frombuffer(raw, dtype=dt).reshape(shape).copy()
    if draw(st.booleans()) and arr.ndim >= 2:
        arr = np.asfortranarray(arr)   # layout must not matter
    return arr


@st.composite
def np_scalars(draw):
    dt = np.dtype(draw(dtypes))
    raw = draw(st.binary(min_size=dt.itemsize, max_size=dt.itemsize))
    return np.frombuffer(raw, dtype=dt)[0]


leaves = st.one_of(
    st.none(), st.booleans(), py_floats,
    st.integers(-(2 ** 200), 2 ** 200),
    st.text(max_size=12), arrays(), np_scalars(),
)
trees = st.recursive(
    leaves,
    lambda kids: st.one_of(st.lists(kids, max_size=4),
                           st.lists(kids, max_size=4).map(tuple),
                           st.dictionaries(st.text(max_size=6), kids, max_size=4)),
    max_leaves=25,
)
states = st.dictionaries(st.text(max_size=8), trees, max_size=6)


def _assert_bit_equal(a, b, path="state"):
    """Same type and the same bits, recursively (dict key order is not part of a state)."""
    assert type(a) is type(b), (path, type(a), type(b))
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for key in a:
            _assert_bit_equal(a[key], b[key], f"{path}.{key}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_bit_equal(x, y, f"{path}[{i}]")
    elif isinstance(a, float):
        assert struct.pack("<d", a) == struct.pack("<d", b), (path, a, b)
    elif isinstance(a, np.ndarray):
        assert a.dtype.str == b.dtype.str and a.shape == b.shape, (path, a.dtype, b.dtype)
        assert np.ascontiguousarray(a).tobytes() == b.tobytes(), path
        assert b.flags.owndata or b.base is None or b.flags.writeable, path
    elif isinstance(a, np.generic):
        assert a.dtype.str == b.dtype.str and a.tobytes() == b.tobytes(), path
    else:
        assert a == b, (path, a, b)


MID, FP = "SupervisoryAdaptiveController", "0123abcd"


@_settings(150)
@given(states)
def test_codec_round_trip_is_bit_exact_and_byte_deterministic(state):
    raw = encode_state(state, MID, FP)
    back = decode_state(raw, MID, FP)
    _assert_bit_equal(state, back)
    # same state, same bytes: twice, after a round trip, and with the dict keys reversed
    assert encode_state(state, MID, FP) == raw
    assert encode_state(back, MID, FP) == raw
    rev = {k: state[k] for k in reversed(list(state))}
    assert encode_state(rev, MID, FP) == raw
    # decoded arrays own their memory: changing them does not touch the original
    for v in back.values():
        if isinstance(v, np.ndarray) and v.size:
            assert v.flags.writeable


@pytest.mark.parametrize("bits", [0xFFF8000000000000, 0x7FF0000000000001, 0x7FF4000000000000])
def test_codec_keeps_python_float_nan_sign_and_payload(bits):
    x = _nan_bits(bits)
    back = decode_state(encode_state({"x": x}, MID, FP), MID, FP)["x"]
    assert struct.pack("<d", back) == struct.pack("<d", x)


# ----------------------------------------------------------- codec fuzzing
def _valid_bytes() -> bytes:
    sac = SupervisoryAdaptiveController(n_max=3, n_init=2, order_window=40, horizon=4,
                                        control_horizon=2, shaping_samples=4)
    for k in range(30):
        sac.step(0.01 * math.sin(0.3 * k), 1.0 if k > 5 else 0.0, 1 if k > 5 else 0)
    return encode_state(sac.get_state(), MID, FP)


VALID = _valid_bytes()


def _decode_only_codec_error(blob: bytes):
    """Decode; the only exception allowed is StateCodecError."""
    try:
        return decode_state(blob, MID, FP)
    except StateCodecError:
        return None


@_settings(150)
@given(st.one_of(st.binary(max_size=200), st.binary(max_size=200).map(lambda b: MAGIC + b)))
def test_random_bytes_raise_only_state_codec_error(blob):
    with pytest.raises(StateCodecError):
        decode_state(blob, MID, FP)


@_settings(150)
@given(cut=st.integers(0, len(VALID) - 1), pos=st.integers(0, len(VALID) - 1),
       xor=st.integers(1, 255), junk=st.binary(min_size=1, max_size=16))
def test_truncated_flipped_or_extended_bytes_raise_state_codec_error(cut, pos, xor, junk):
    assert decode_state(VALID, MID, FP)   # the unmutated bytes decode
    flipped = VALID[:pos] + bytes([VALID[pos] ^ xor]) + VALID[pos + 1:]
    for blob in (VALID[:cut], flipped, VALID + junk, VALID[:cut] + junk + VALID[cut:]):
        with pytest.raises(StateCodecError):
            decode_state(blob, MID, FP)
    # bytes of another model or interface
    for mid, fp in ((MID + "x", FP), (MID, FP + "0")):
        with pytest.raises(StateCodecError):
            decode_state(VALID, mid, fp)


def _signed(payload: bytes, mid: str = MID, fp: str = FP, version: int = 1) -> bytes:
    """A well-formed envelope (magic, version, header, length, SHA-256) around ``payload``."""
    body = (MAGIC + struct.pack(">H", version) + struct.pack(">H", len(mid)) + mid.encode()
            + struct.pack(">H", len(fp)) + fp.encode() + struct.pack(">Q", len(payload))
            + payload)
    return body + hashlib.sha256(body).digest()


#: Field values a hand-made or corrupted payload may hold (every type JSON can carry).
json_leaves = st.one_of(
    st.none(), st.booleans(), st.integers(-(2 ** 70), 2 ** 70),
    st.floats(allow_nan=False, allow_infinity=False), st.text(max_size=8),
    st.sampled_from(["n", "b", "i", "f", "s", "g", "a", "d", "l", "u", "<f8", ">i4", "|b1",
                     "f8,f8", "O", "<U3", "V8", "M8", "(2,)f8", "i0", "-1", "--5", "0x1p+0",
                     "nan", "inf", "AAAA", "AA==", "A", "\u00b2", "1" * 5000]))
shapes_any = st.lists(st.one_of(st.integers(-2, 4), st.integers(0, 2 ** 70), st.booleans(),
                                json_leaves), max_size=3)


B64_8 = "AAAAAAAAAAA="   # 8 zero bytes


@st.composite
def payload_nodes(draw, kids):
    """A node with a codec tag and fields that are each plausible or broken."""
    tag = draw(st.sampled_from(["n", "b", "i", "f", "s", "g", "a", "d", "l", "u", "z", 1]))
    node = {"t": tag}
    if tag == "d":
        node["v"] = draw(st.dictionaries(st.text(max_size=4), kids, max_size=3))
    elif tag in ("l", "u"):
        node["v"] = draw(st.lists(kids, max_size=3))
    elif tag == "i":
        node["v"] = draw(st.one_of(st.integers(-(2 ** 70), 2 ** 70).map(str), json_leaves,
                                   st.sampled_from(["--5", "-", "", "+1", "1_0", " 1"])))
    elif tag in ("g", "a"):
        node["d"] = draw(st.one_of(st.sampled_from(["<f8", ">i8", "|b1", "<c16", "<f2"]),
                                   json_leaves))
        node["v"] = draw(st.one_of(st.sampled_from([B64_8, "", "AAAA"]), json_leaves))
        if tag == "a":
            node["s"] = draw(st.one_of(st.lists(st.integers(0, 3), max_size=3), shapes_any))
    elif draw(st.booleans()):
        node["v"] = draw(json_leaves)
    return node


payload_trees = st.recursive(st.builds(lambda: {"t": "n"}), lambda kids: payload_nodes(kids),
                             max_leaves=12)

#: Minimal payload nodes that pass the checksum and escape the codec as another exception.
ESCAPING_NODES = {
    "double-minus": {"t": "i", "v": "--5"},              # ValueError from int()
    "superscript-digit": {"t": "i", "v": "\u00b2"},      # str.isdigit() is True; int() fails
    "5000-digits": {"t": "i", "v": "1" * 5000},          # int() digit limit (Python 3.11)
    "shape-overflow": {"t": "a", "d": "<f8", "s": [0, 2 ** 70], "v": ""},    # OverflowError
    "shape-wraps": {"t": "a", "d": "<f8", "s": [2 ** 32, 2 ** 32], "v": ""},  # reshape ValueError
}
DEEP = 3000   # nested lists -> RecursionError (json.loads / _dec)


def _payload(node) -> bytes:
    if node == "deep":
        return (b'{"t":"d","v":{"x":' + b'{"t":"l","v":[' * DEEP + b'{"t":"n"}'
                + b"]}" * DEEP + b"}}")
    return json.dumps({"t": "d", "v": {"x": node}}).encode("ascii")


@_settings(300)
@given(payload_trees)
@example(ESCAPING_NODES["double-minus"])
@example(ESCAPING_NODES["shape-overflow"])
@example(ESCAPING_NODES["shape-wraps"])
def test_resigned_payloads_raise_only_state_codec_error(tree):
    """Payloads that pass the checksum: a dict or StateCodecError, never another exception."""
    state = _decode_only_codec_error(_signed(_payload(tree)))
    assert state is None or isinstance(state, dict)


@pytest.mark.parametrize("name", [*ESCAPING_NODES, "deep"])
def test_minimal_resigned_payloads_escaping_the_codec(name):
    blob = _signed(_payload("deep" if name == "deep" else ESCAPING_NODES[name]))
    try:
        decode_state(blob, MID, FP)
    except StateCodecError:
        return
    except BaseException as exc:   # noqa: BLE001 - the point of the test
        raise AssertionError(f"{type(exc).__name__}: {exc!s:.80}") from None
    raise AssertionError("decoded a malformed state")


# ======================================================= controller state
SMALL = dict(n_max=4, n_init=2, order_window=40, horizon=8, control_horizon=3,
             shaping_samples=8, estimation_window=120, change_window_1=20, change_window_2=20)


@st.composite
def programs(draw):
    """A random motion program: segments of (u_ref, direction, samples), plant arm and seed."""
    segs = draw(st.lists(st.tuples(st.sampled_from([-1.0, -0.5, 0.0, 0.5, 1.0]),
                                   st.integers(5, 80)), min_size=2, max_size=7))
    u_ref, dirs = [], []
    for level, n in segs:
        u_ref += [level] * n
        dirs += [int(np.sign(level))] * n
    split = draw(st.integers(1, len(u_ref) - 1))
    arm = draw(st.sampled_from([0.0, 0.5, 1.0]))
    seed = draw(st.integers(0, 2 ** 16))
    preset = draw(st.sampled_from(["default", "paper", "small"]))
    return u_ref, dirs, split, arm, seed, preset


def _controller(preset: str) -> SupervisoryAdaptiveController:
    if preset == "small":
        return SupervisoryAdaptiveController(ControllerParameters(**SMALL))
    return SupervisoryAdaptiveController(ControllerParameters.preset(preset))


def _flat_bits(out: dict) -> dict:
    res = {}
    for k, v in out.items():
        if isinstance(v, np.ndarray):
            res[k] = v.tobytes()
        elif isinstance(v, float):
            res[k] = struct.pack("<d", v)
        else:
            res[k] = (type(v).__name__, v)
    return res


@_settings(25)
@given(programs())
def test_controller_state_round_trip_continues_bit_identically(prog):
    u_ref, dirs, split, arm, seed, preset = prog
    sac = _controller(preset)
    plant = CMMPlant(PlantParameters(arm_extension=arm, seed=seed))
    out = plant.outputs()
    for k in range(split):
        o = sac.step(out.y, u_ref[k], dirs[k])
        out = plant.step(o["u"], 0.0025)
    st0 = sac.get_state()
    st_copy = copy.deepcopy(st0)
    raw = encode_state(st0, MID, FP)
    # restored from the dict (on an instance with other parameters) and from the bytes
    direct = SupervisoryAdaptiveController(n_max=2, n_init=1, order_window=20, horizon=2,
                                           control_horizon=1)
    direct.set_state(st0)
    via_bytes = _controller("default")
    via_bytes.set_state(decode_state(raw, MID, FP))
    plant_state = plant.get_state()
    runs = []
    for ctl in (sac, direct, via_bytes):
        p = CMMPlant(PlantParameters(arm_extension=arm, seed=seed))
        p.set_state(copy.deepcopy(plant_state))
        o_p = p.outputs()
        trace = []
        for k in range(split, len(u_ref)):
            o = ctl.step(o_p.y, u_ref[k], dirs[k])
            trace.append(_flat_bits(o))
            o_p = p.step(o["u"], 0.0025)
        runs.append((trace, encode_state(ctl.get_state(), MID, FP)))
    assert runs[1][0] == runs[0][0]
    assert runs[2][0] == runs[0][0]
    # the final states agree byte for byte, and get_state handed out copies
    assert runs[1][1] == runs[0][1] == runs[2][1]
    _assert_bit_equal(st_copy, st0)


@_settings(20)
@given(ys=st.lists(st.one_of(signal, st.sampled_from([0.0, 1e3, -1e3, 1e-300])),
                   min_size=2, max_size=200),
       dirs=st.lists(st.sampled_from([-1, 0, 1]), min_size=1, max_size=10),
       split=st.floats(0.05, 0.95))
def test_controller_round_trip_on_arbitrary_measurements(ys, dirs, split):
    """Open-loop, arbitrary finite y (incl. 1e3 and 1e-300) and direction flips: still bit-exact."""
    n = len(ys)
    d = [dirs[(k * len(dirs)) // n] for k in range(n)]
    u_ref = [0.5 * x for x in d]
    ks = max(1, min(n - 1, int(split * n)))
    a = _controller("small")
    for k in range(ks):
        out = a.step(ys[k], u_ref[k], d[k])
        assert math.isfinite(out["u"])
    b = _controller("default")
    b.set_state(decode_state(encode_state(a.get_state(), MID, FP), MID, FP))
    for k in range(ks, n):
        oa, ob = a.step(ys[k], u_ref[k], d[k]), b.step(ys[k], u_ref[k], d[k])
        assert _flat_bits(oa) == _flat_bits(ob)
        assert math.isfinite(oa["u"])
        assert a.params.u_min <= oa["u"] <= a.params.u_max
