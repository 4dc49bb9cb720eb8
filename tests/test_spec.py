"""Variable specs: every dtype, shape and rule, and the messages of refusals."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dsim import codec
from dsim.spec import Var, VarError


@pytest.mark.parametrize("spec, value, canonical", [
    (Var("a.x"), 1, 1.0),
    (Var("a.x"), np.float32(0.5), 0.5),
    (Var("a.i", "int64"), np.int16(-3), -3),
    (Var("a.b", "bool"), np.bool_(True), True),
    (Var("a.s", "str"), "ü", "ü"),
    (Var("a.y", "bytes"), bytearray(b"\x00\x01"), b"\x00\x01"),
    (Var("a.x", nonfinite=True), float("nan"), None),
])
def test_scalars_accepted_in_canonical_form(spec, value, canonical):
    v = spec.validate(value)
    assert type(v) is type(canonical) or canonical is None
    if canonical is not None:
        assert v == canonical


@pytest.mark.parametrize("spec, value, words", [
    (Var("a.x"), "1.0", "a.x = '1.0' refused: dtype float64 expects a real number"),
    (Var("a.x"), True, "dtype float64"),
    (Var("a.x"), float("inf"), "must be finite"),
    (Var("a.x", limits=(0, 1)), 1.5, "a.x = 1.5 refused: outside the limits [0, 1]"),
    (Var("a.i", "int64"), 1.0, "dtype int64 expects an integer"),
    (Var("a.i", "int64"), 2**63, "int64 range"),
    (Var("a.b", "bool"), 1, "dtype bool"),
    (Var("a.s", "str"), b"x", "dtype str"),
    (Var("a.y", "bytes"), "x", "dtype bytes"),
    (Var("a.v", shape=(3,)), [1.0, 2.0], "shape (2,) is not the declared (3,)"),
    (Var("a.v", shape=(3,)), [1.0, float("nan"), 2.0], "must be finite"),
    (Var("a.v", shape=(3,)), [[1], [2, 3]], "regular array"),
    (Var("a.v", shape=(3,)), 1.0, "expects an array"),
    (Var("a.v", shape=(3,)), ["a", "b", "c"], "real numbers"),
    (Var("a.v", shape=(2,), limits=(-1, 1)), [0.0, -2.0], "outside the limits"),
    (Var("a.n", "int64", shape=(2,)), [1.5, 2.0], "dtype int64 expects integers"),
    (Var("a.f", "bool", shape=(2,)), [1, 0], "dtype bool"),
])
def test_refusals_name_variable_value_and_rule(spec, value, words):
    with pytest.raises(VarError) as err:
        spec.validate(value)
    assert words in str(err.value) and spec.name in str(err.value)


def test_arrays_are_copied_and_read_only():
    src = np.zeros(3)
    v = Var("a.v", shape=(3,)).validate(src)
    src[0] = 5.0
    assert v[0] == 0.0 and not v.flags.writeable
    assert Var("a.n", "int64", shape=(2,)).validate(np.array([1, 2], np.int8)).dtype == np.int64


@pytest.mark.parametrize("kwargs, words", [
    ({"name": "nodot"}, "<owner>.<name>"),
    ({"name": "a.x", "dtype": "float32"}, "dtype 'float32'"),
    ({"name": "a.x", "kind": "event"}, "kind 'event'"),
    ({"name": "a.x", "shape": (0,)}, "positive ints"),
    ({"name": "a.x", "dtype": "str", "shape": (2,)}, "scalars"),
    ({"name": "a.x", "limits": (1, 0)}, "low <= high"),
    ({"name": "a.x", "dtype": "int64", "nonfinite": True}, "float64 only"),
])
def test_bad_specs(kwargs, words):
    with pytest.raises(VarError, match=words):
        Var(**kwargs)


def test_spec_round_trips_through_a_dict():
    v = Var("a.v", "int64", (2, 3), "mm", "stream", (-5, 5), True, "desc")
    assert Var.from_dict(v.to_dict()) == v
    with pytest.raises(VarError, match="malformed variable spec"):
        Var.from_dict({"name": "a.v"})


@given(st.one_of(st.none(), st.integers(), st.floats(), st.text(), st.binary(), st.booleans(),
                 st.lists(st.floats(), max_size=5), st.dictionaries(st.text(), st.integers(), max_size=3)))
def test_validation_never_fails_other_than_with_var_error(value):
    for spec in (Var("a.x", limits=(-1e3, 1e3)), Var("a.i", "int64"), Var("a.v", shape=(3,)), Var("a.s", "str"),
                 Var("a.b", "bool", shape=(2,))):
        try:
            spec.validate(value)
        except VarError as exc:
            assert spec.name in str(exc)


def _payload(value, spec):
    """What Bus hands Var.receive: the (code, data) of the value's array ext."""
    ext = codec.wire(np.asarray(value, spec.numpy_dtype))
    return (ext.code, ext.data)


@pytest.mark.parametrize("spec, value", [
    (Var("a.v", shape=(3,)), [1.0, -2.0, 3.5]),
    (Var("a.m", shape=(2, 3), limits=(-10, 10)), [[1, 2, 3], [4, 5, -6]]),
    (Var("a.n", "int64", shape=(2,), limits=(0, 9)), [0, 9]),
    (Var("a.b", "bool", shape=(2,)), [True, False]),
    (Var("a.big", shape=(200,)), np.linspace(0, 1, 200)),  # past FEW: checked with numpy
    (Var("a.o", shape=(2,)), [1e308, 1e308]),  # finite, though their sum overflows
    (Var("a.f", shape=(2,), nonfinite=True), [np.inf, np.nan]),
])
def test_received_arrays_and_encoded_writes_agree_with_validate(spec, value):
    expected = spec.validate(value)
    got = spec.receive(_payload(value, spec))
    assert got.dtype == expected.dtype and got.shape == expected.shape and not got.flags.writeable
    assert np.array_equal(got, expected, equal_nan=spec.dtype == "float64")
    v, wired = spec.encode(np.asarray(value, spec.numpy_dtype))
    assert np.array_equal(v, expected, equal_nan=spec.dtype == "float64") and not v.flags.writeable
    assert wired == codec.wire(expected)


@pytest.mark.parametrize("spec, payload, words", [
    (Var("a.v", shape=(3,)), _payload([1.0, np.nan, 2.0], Var("a.v", shape=(3,))), "must be finite"),
    (Var("a.v", shape=(2,)), _payload([1e308, np.inf], Var("a.v", shape=(2,))), "must be finite"),
    (Var("a.v", shape=(2,), limits=(0, 1)), _payload([0.5, 1.5], Var("a.v", shape=(2,))), "outside the limits"),
    (Var("a.v", shape=(3,)), _payload([1.0, 2.0], Var("a.v", shape=(2,))), "shape (2,) is not the declared (3,)"),
    (Var("a.v", shape=(2,)), _payload([1, 2], Var("a.n", "int64", shape=(2,))), None),  # ints widen, as in validate
    (Var("a.v", shape=(2,)), (1, b"\x93\xa3<f8"), "malformed array"),
    (Var("a.v", shape=(2,)), (7, b""), "unknown msgpack ext type 7"),
    (Var("a.v", shape=(2,)), 3.0, "expects an array"),
])
def test_received_payloads_that_are_not_the_usual_form_go_through_the_full_checks(spec, payload, words):
    if words is None:
        assert spec.receive(payload).tolist() == [1.0, 2.0]
        return
    with pytest.raises(VarError) as err:
        spec.receive(payload)
    assert words in str(err.value) and spec.name in str(err.value)


def test_a_non_canonical_but_valid_msgpack_array_is_accepted():
    """Another writer may pack the array's bytes as bin32 and the shape as uint64: not the cached prefix, still valid."""
    raw = np.array([1.0, 2.0]).tobytes()
    data = b"\x93\xa3<f8\x91\xcf" + (2).to_bytes(8, "big") + b"\xc6" + len(raw).to_bytes(4, "big") + raw
    assert Var("a.v", shape=(2,)).receive((1, data)).tolist() == [1.0, 2.0]


@pytest.mark.parametrize("value", [float("nan"), float("inf"), 1, np.float64(2.0), True, "1"])
def test_the_plain_float_shortcut_changes_no_answer(value):
    spec = Var("a.x")
    try:
        expected = spec.validate(value)
    except VarError as exc:
        with pytest.raises(VarError, match=str(exc).split(" refused")[0]):
            spec.encode(value)
        return
    assert spec.encode(value) == (expected, expected) and type(spec.encode(value)[0]) is float
