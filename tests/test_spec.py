"""Variable specs: every dtype, shape and rule, and the messages of refusals."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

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
