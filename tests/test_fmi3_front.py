"""The FMI 3.0 front binary's refusals and the independent variable, through fmpy's ``FMU3Slave``.

Three calls that once went wrong on the built FMI 3.0 FMUs (``cosim/fmi/native/fmu3_proxy.c`` in
front of pythonfmu3's binary), each now held here:

* a get or set whose ``nValues`` is not the number of values of its value references (an array
  counts its elements) is fmi3Error with a message naming both counts, in every mode and whether
  or not the value window would serve the call; nothing is written to the host's buffer and
  nothing set is changed. pythonfmu3's binary takes ``nValues`` on trust: too few values were
  fmi3OK with values missing, too many a Python exception left set in the host (or a crash);
* ``fmi3GetFloat64`` of ``time`` (value reference 0, the independent variable), alone or among
  other variables, is fmi3OK and gives the FMU's time; setting it is fmi3Error;
* ``fmi3SetFMUState(NULL)`` is fmi3Error with a message, as ``fmi2SetFMUstate(NULL)`` is (it was
  fmi3Fatal), and so are the other FMU-state calls given a NULL state or a NULL place for their
  result (one of which crashed the host); freeing no state does nothing.

Each case runs in a child interpreter (:mod:`childproc`), so that a crash fails that case only.
"""
from __future__ import annotations

import json
import struct
from ctypes import POINTER, byref, c_bool, c_double, c_int32, c_size_t, c_ubyte, c_uint32, c_void_p, cast

import pytest

from childproc import run_body
from cosim.fmi.specs import FMUS

MODELS = [spec.model_identifier for spec in FMUS]
OK, ERROR = 0, 3
#: What a refused get must leave in the host's buffer.
SENTINEL = -12345.0


def in_child(body: str, *args):
    """Run ``body(*args)`` of this module in a new interpreter; return its last stdout line as JSON."""
    return json.loads(run_body(__file__, body, *args, timeout=120).strip().splitlines()[-1])


def _bits(x: float) -> str:
    return struct.pack("<d", x).hex()


def _all_bits(values) -> list:
    return [_bits(x) for x in values]


# ----------------------------------------------------------- child side
class Front:
    """One instance of an FMI 3.0 FMU, called through fmpy's raw functions; messages kept."""

    def __init__(self, fmu: str):
        from fmpy import extract, read_model_description
        from fmpy.fmi3 import FMU3Slave

        folder = extract(fmu)
        self.md = read_model_description(folder)
        self.messages = []
        self.slave = FMU3Slave(guid=self.md.guid, unzipDirectory=folder,
                               modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName="front")
        self.slave.instantiate(logMessage=lambda env, status, category, message: self.messages.append(
            (status, message.decode("utf-8", "replace"))))
        self.f, self.c = self.slave._functions, self.slave.component
        self.vars = {v.name: v for v in self.md.modelVariables}

    def size(self, name: str) -> int:
        n = 1
        for dim in self.vars[name].dimensions:
            n *= int(dim.start)
        return n

    def call(self, name, *args):
        """``name(instance, *args)``: (status, the messages it logged)."""
        seen = len(self.messages)
        return self.f[name](self.c, *args), self.messages[seen:]

    def access(self, action: str, ctype, type_name: str, names, values_or_n):
        """fmi3Get/Set<type_name> of the variables ``names``: (status, messages, the buffer's values)."""
        vrs = [self.vars[n].valueReference if isinstance(n, str) else n for n in names]
        if action == "Get":
            buf = (ctype * max(values_or_n, 1))(*([SENTINEL] * max(values_or_n, 1) if ctype is c_double else []))
            n = values_or_n
        else:
            buf = (ctype * max(len(values_or_n), 1))(*values_or_n)
            n = len(values_or_n)
        status, msgs = self.call(f"fmi3{action}{type_name}", (c_uint32 * len(vrs))(*vrs), c_size_t(len(vrs)), buf,
                                 c_size_t(n))
        return status, msgs, list(buf)[:n]

    def get(self, names, n):
        return self.access("Get", c_double, "Float64", names, n)

    def set(self, names, values):
        return self.access("Set", c_double, "Float64", names, values)

    def enter(self, start=0.0):
        status, msgs = self.call("fmi3EnterInitializationMode", c_bool(False), c_double(0.0), c_double(start),
                                 c_bool(False), c_double(0.0))
        assert status == OK, msgs

    def start(self, start=0.0):
        self.enter(start)
        status, msgs = self.call("fmi3ExitInitializationMode")
        assert status == OK, msgs

    def step(self, t, h):
        flags = [c_bool(), c_bool(), c_bool()]
        status, msgs = self.call("fmi3DoStep", c_double(t), c_double(h), c_bool(True), byref(flags[0]),
                                 byref(flags[1]), byref(flags[2]), byref(c_double()))
        assert status == OK, msgs


def _ports(front: Front):
    """The first Float64 input array and output array of the FMU: (input, output)."""
    def first(causality):
        return next(v.name for v in front.md.modelVariables
                    if v.type == "Float64" and v.causality == causality and v.dimensions)
    return first("input"), first("output")


def _miscounts(fmu: str, mode: str):
    """Child: Float64 gets and sets with every wrong count, in ``mode``; what each returned and left."""
    front = Front(fmu)
    inp, out = _ports(front)
    n_in, n_out = front.size(inp), front.size(out)
    if mode != "instantiated":
        front.enter()
    if mode == "stepping":   # the value window serves the calls whose counts agree
        status, msgs = front.call("fmi3ExitInitializationMode")
        assert status == OK, msgs
        front.step(0.0, 1e-3)
    good = [0.25 * (i + 1) for i in range(n_in)]
    assert front.set([inp], good)[0] == OK
    rows = []
    for names, right in (([out], n_out), ([inp], n_in), ([out, inp], n_out + n_in), (["time", out], 1 + n_out)):
        for n in (right - 1, right + 1, right + 5, 0):
            status, msgs, got = front.get(names, n)
            rows.append({"call": f"get {names}", "n": n, "right": right, "status": status, "messages": msgs,
                         "untouched": all(x == SENTINEL for x in got)})
    for names, right in (([inp], n_in), ([inp, inp], 2 * n_in)):
        for n in (right - 1, right + 1, 0):
            status, msgs, _ = front.set(names, [9.0] * n)
            rows.append({"call": f"set {names}", "n": n, "right": right, "status": status, "messages": msgs})
    # the right counts still work, and no refused set changed the input
    status, msgs, back = front.get([inp], n_in)
    print(json.dumps({"rows": rows, "right": [status, _all_bits(back) == _all_bits(good), msgs]}))


@pytest.mark.parametrize("mode", ["instantiated", "initializing", "stepping"])
@pytest.mark.parametrize("model", MODELS)
def test_a_value_count_that_is_not_the_references_is_an_error_naming_it(fmu3_dir, model, mode):
    out = in_child("_miscounts", str(fmu3_dir / f"{model}.fmu"), mode)
    for row in out["rows"]:
        assert row["status"] == ERROR, row
        named = f"nValues = {row['n']},", f"have {row['right']} value"
        assert any(s == ERROR and all(w in m for w in named) for s, m in row["messages"]), row
        assert row.get("untouched", True), f"{row['call']} wrote into the host's buffer"
    status, unchanged, msgs = out["right"]
    assert status == OK and unchanged, out["right"]


def _other_types(fmu: str):
    """Child: Int32 and Boolean gets and sets with wrong counts, and with the right ones."""
    front = Front(fmu)
    rows = []
    cases = (("Int32", c_int32, "hidden0", 0), ("Boolean", c_bool, "external_reference", False))
    for type_name, ctype, name, value in cases:
        for n in (0, 2, 3):
            status, msgs, _ = front.access("Get", ctype, type_name, [name], n)
            rows.append([f"fmi3Get{type_name}", n, status, msgs])
            status, msgs, _ = front.access("Set", ctype, type_name, [name], [value] * n)
            rows.append([f"fmi3Set{type_name}", n, status, msgs])
        status, msgs, _ = front.access("Get", ctype, type_name, [name], 1)
        rows.append([f"fmi3Get{type_name}", 1, status, msgs])
    print(json.dumps(rows))


def test_other_types_refuse_a_wrong_count_too(fmu3_dir):
    for call, n, status, msgs in in_child("_other_types", str(fmu3_dir / "CompositeNNController.fmu")):
        if n == 1:   # the right count
            assert status == OK, (call, msgs)
        else:
            assert status == ERROR and any(f"{call}: nValues = {n}," in m for _, m in msgs), (call, n, status, msgs)


def _time(fmu: str):
    """Child: time read alone and among other variables through the life cycle; time set."""
    front = Front(fmu)
    _, out = _ports(front)
    n = front.size(out)
    seen = []

    def read(when):
        alone = front.get(["time"], 1)
        first = front.get(["time", out], 1 + n)
        last = front.get([out, "time", "time"], n + 2)
        plain = front.get([out], n)
        seen.append({"when": when, "statuses": [alone[0], first[0], last[0], plain[0]],
                     "messages": alone[1] + first[1] + last[1] + plain[1],
                     "time": [_bits(alone[2][0]), _bits(first[2][0]), _bits(last[2][n]), _bits(last[2][n + 1])],
                     "others": [_all_bits(first[2][1:]) == _all_bits(plain[2]),
                                _all_bits(last[2][:n]) == _all_bits(plain[2])]})
    read("instantiated")
    front.enter(1.5)
    read("initializing")
    front.call("fmi3ExitInitializationMode")
    t = 1.5
    for _ in range(3):
        front.step(t, 1e-3)
        t += 1e-3
    read("stepping")
    status, msgs, _ = front.set(["time"], [2.0])
    print(json.dumps({"seen": seen, "expected": [_bits(0.0), _bits(1.5), _bits(t)], "set": [status, msgs],
                      "after": _bits(front.get(["time"], 1)[2][0])}))


@pytest.mark.parametrize("model", MODELS)
def test_time_is_got_alone_and_among_other_variables(fmu3_dir, model):
    out = in_child("_time", str(fmu3_dir / f"{model}.fmu"))
    for seen, expected in zip(out["seen"], out["expected"]):
        assert seen["statuses"] == [OK] * 4, seen
        assert seen["time"] == [expected] * 4, seen
        assert seen["others"] == [True, True], f"the other values read beside time differ: {seen}"
    status, msgs = out["set"]
    assert status == ERROR and any("time (valueReference 0) is the independent variable" in m for _, m in msgs), msgs
    assert out["after"] == out["expected"][-1]


def _null_states(fmu: str):
    """Child: every FMU-state call with a NULL state or result place; then a real state still works."""
    front = Front(fmu)
    front.start()
    size, data = c_size_t(), (c_ubyte * 8)()
    rows = [["fmi3SetFMUState", *front.call("fmi3SetFMUState", c_void_p())],
            ["fmi3GetFMUState", *front.call("fmi3GetFMUState", cast(None, POINTER(c_void_p)))],
            ["fmi3SerializedFMUStateSize", *front.call("fmi3SerializedFMUStateSize", c_void_p(), byref(size))],
            ["fmi3SerializeFMUState", *front.call("fmi3SerializeFMUState", c_void_p(), data, c_size_t(8))],
            ["fmi3DeserializeFMUState", *front.call("fmi3DeserializeFMUState", data, c_size_t(8),
                                                     cast(None, POINTER(c_void_p)))]]
    none = c_void_p()
    free_none = front.call("fmi3FreeFMUState", byref(none))[0]
    state = c_void_p()
    got = front.call("fmi3GetFMUState", byref(state))[0]
    front.step(0.0, 1e-3)
    restored = front.call("fmi3SetFMUState", state)[0]
    time_back = _bits(front.get(["time"], 1)[2][0])
    freed = front.call("fmi3FreeFMUState", byref(state))[0]
    print(json.dumps({"rows": rows, "free none": free_none, "real": [got, restored, freed, state.value],
                      "time back": time_back}))


@pytest.mark.parametrize("model", MODELS)
def test_a_null_fmu_state_is_an_error_with_a_message(fmu3_dir, model):
    out = in_child("_null_states", str(fmu3_dir / f"{model}.fmu"))
    for name, status, msgs in out["rows"]:
        assert status == ERROR, (name, status, msgs)
        assert any(s == ERROR and m.startswith(f"{name}: ") and "is NULL" in m for s, m in msgs), (name, msgs)
    assert out["free none"] == OK
    got, restored, freed, handle = out["real"]
    assert [got, restored, freed] == [OK, OK, OK] and handle is None, out["real"]   # a freed handle is NULL
    assert out["time back"] == _bits(0.0)


def _null_state_fmi2(fmu: str):
    """Child: fmi2SetFMUstate(NULL) on the FMI 2.0 FMU, the behaviour FMI 3.0's now has."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    folder = extract(fmu)
    md = read_model_description(folder)
    slave = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="front2")
    slave.instantiate()
    print(json.dumps(slave._functions["fmi2SetFMUstate"](slave.component, c_void_p())))


def test_fmi3_refuses_a_null_state_as_fmi2_does(fmu_dir, fmu3_dir):
    assert in_child("_null_state_fmi2", str(fmu_dir / "FlexibleJointRobot.fmu")) == ERROR
