"""`dsim set` fuzzed (issue 8): any text on the command line, any payload at a set queryable; each is a value,
or a refusal that names the variable; the owner keeps serving."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from dsim import VarError, keys
from dsim.cli import CliError, parse_value
from dsim.spec import Var

SPECS = [Var("p.x", limits=(-1.0, 1.0), settable=True), Var("p.n", "int64", settable=True),
         Var("p.v", shape=(3,), settable=True), Var("p.on", "bool", settable=True), Var("p.s", "str", settable=True),
         Var("p.b", "bytes", settable=True)]


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(SPECS), st.text(max_size=30))
def test_any_command_line_value_parses_or_is_refused_by_name(spec, text):
    try:
        value = parse_value(text, spec)
    except CliError as exc:
        assert spec.name in str(exc)
        return
    try:
        spec.encode(value)  # what the owner does with it
    except VarError as exc:
        assert spec.name in str(exc)


PAYLOADS = st.recursive(st.none() | st.booleans() | st.integers(-2**63, 2**63 - 1) | st.floats() | st.text(max_size=8)
                        | st.binary(max_size=8), lambda kids: st.lists(kids, max_size=4)
                        | st.dictionaries(st.text(max_size=5), kids, max_size=3), max_leaves=8)


def test_any_set_request_is_answered_and_the_owner_keeps_serving(make_bus):
    owner = make_bus("p", outputs=SPECS)
    owner.write("p.x", 0.0)
    owner.end_step()
    client = make_bus("cli", observer=True)
    key = keys.setter(owner.session_name, "p")

    @settings(max_examples=60, deadline=None)
    @given(st.one_of(st.fixed_dictionaries({"var": st.sampled_from([s.name for s in SPECS] + ["q.y"]),
                                            "value": PAYLOADS}), PAYLOADS))
    def ask(request):
        replies = client.query(key, request, timeout=5.0)
        assert len(replies) == 1
        ok, answer = replies[0]
        if ok:
            assert answer["ok"] and answer["var"] == request["var"]
        else:
            assert isinstance(answer, str) and answer

    ask()
    (raw,) = client.z.get(key, payload=b"\xc1 not msgpack", timeout=5.0)
    assert raw.err is not None and raw.err.payload.to_string()
    ok, answer = client.query(key, {"var": "p.x", "value": 0.5})[0]
    assert ok and answer["value"] == 0.5  # still serving
