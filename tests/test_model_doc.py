"""docs/model.md's default-parameter tables agree with the built FMUs.

A default table is a Markdown table whose header has the columns "FMU
variables", "default" and "unit", under a heading that names one FMU's model
identifier in backticks. In a row, "FMU variables" lists variable names
(``l[1], l[2]``; ``theta0[1..12]`` for a range), "default" one value per
variable, or one value for all of them (``1.0, 1.0``; ``0.1 pi``; ``false``),
and "unit" one unit per variable or one for all (``-`` for none), spelled as
in the modelDescription.
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import pytest
from fmpy import read_model_description

DOC = Path(__file__).resolve().parents[1] / "docs" / "model.md"

MODELS = ("FlexibleJointRobot", "CompositeNNController", "AdaptiveManifoldController")


def _joints(*names):
    return {f"{n}[{i}]" for n in names for i in (1, 2)}


#: Parameters each FMU's table must list.
REQUIRED = {
    "FlexibleJointRobot": _joints("l", "m", "K", "J", "B", "alpha0", "alpha1", "beta1", "alpha2", "beta2",
                                  "q0", "qf0") | {"g0"},
    "CompositeNNController": _joints("Lambda", "Kv", "Ku", "Kf", "K_nom", "A")
    | {"Gamma0", "Gamma1", "k", "sigma_mod", "M0", "M1", "r_dead", "gamma", "hidden0", "hidden1", "seed",
       "v_scale", "omega"},
    "AdaptiveManifoldController": _joints("Lambda", "Kv", "Kf", "K_nom", "A")
    | {"gamma", "Gamma_theta", "theta_bound", "h0_filter", "omega"} | {f"theta0[{k}]" for k in range(1, 13)},
}

_RULE = re.compile(r"^\|(\s*:?-+:?\s*\|)+\s*$")
_RANGE = re.compile(r"^(?P<name>\w+)\[(?P<lo>\d+)\.\.(?P<hi>\d+)\]$")
_NUMBER = re.compile(r"^(?P<num>[-+]?(\d+(\.\d*)?|\.\d+)([eE][-+]?\d+)?)?\s*(?P<pi>pi)?$")


def _cells(line: str):
    return [c.strip() for c in line.strip().strip("|").split("|")]


def _split(cell: str):
    return [part.strip().strip("`").strip() for part in cell.replace("`", "").split(",")]


def _variables(cell: str):
    out = []
    for name in _split(cell):
        m = _RANGE.match(name)
        if m:
            out += [f"{m['name']}[{k}]" for k in range(int(m["lo"]), int(m["hi"]) + 1)]
        else:
            out.append(name)
    return out


def parse_value(text: str):
    """``"1.0"`` -> 1.0, ``"0.1 pi"`` -> 0.1 * pi, ``"pi"`` -> pi, ``"true"``/``"false"`` -> bool."""
    text = text.strip()
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    m = _NUMBER.match(text)
    if not m or not (m["num"] or m["pi"]):
        raise ValueError(f"not a default value: {text!r}")
    value = float(m["num"]) if m["num"] else 1.0
    return value * math.pi if m["pi"] else value


def default_tables(text: str):
    """``{model: [(variable, value, unit, line number), ...]}`` from the default tables of ``text``."""
    out = {}
    model = None
    lines = text.splitlines()
    for n, line in enumerate(lines):
        if line.startswith("#"):
            named = [m for m in re.findall(r"`(\w+)`", line) if m in MODELS]
            model = named[0] if named else None
            continue
        if not (line.startswith("|") and n + 1 < len(lines) and _RULE.match(lines[n + 1])):
            continue
        header = [c.lower() for c in _cells(line)]
        if not {"fmu variables", "default", "unit"} <= set(header):
            continue
        assert model is not None, f"docs/model.md line {n + 1}: a default table under no heading naming an FMU"
        col = {key: header.index(key) for key in ("fmu variables", "default", "unit")}
        for k in range(n + 2, len(lines)):
            if not lines[k].startswith("|"):
                break
            cells = _cells(lines[k])
            names = _variables(cells[col["fmu variables"]])
            values = [parse_value(v) for v in _split(cells[col["default"]])]
            units = _split(cells[col["unit"]])
            for what, items in (("values", values), ("units", units)):
                assert len(items) in (1, len(names)), (
                    f"docs/model.md line {k + 1}: {len(names)} variables but {len(items)} {what}")
            values = values * len(names) if len(values) == 1 else values
            units = units * len(names) if len(units) == 1 else units
            out.setdefault(model, []).extend(
                (name, value, unit, k + 1) for name, value, unit in zip(names, values, units))
    return out


def mismatches(rows, model_description):
    """Messages for every documented default that is not the FMU's start value (or unit)."""
    variables = {v.name: v for v in model_description.modelVariables}
    found = []
    seen = set()
    for name, value, unit, line in rows:
        where = f"docs/model.md line {line}: {model_description.modelName}.{name}"
        if name in seen:
            found.append(f"{where} is listed twice")
        seen.add(name)
        v = variables.get(name)
        if v is None:
            found.append(f"{where} is not a variable of the FMU")
            continue
        if v.type == "Boolean":
            same = isinstance(value, bool) and value == (str(v.start).lower() == "true")
        elif v.type == "Integer":
            same = not isinstance(value, bool) and float(value).is_integer() and int(value) == int(v.start)
        else:
            same = not isinstance(value, bool) and math.isclose(value, float(v.start), rel_tol=1e-12, abs_tol=0.0)
        if not same:
            found.append(f"{where} = {value!r} in the document, start value {v.start!r} in the FMU")
        fmu_unit = v.unit or (v.declaredType.unit if v.declaredType is not None else None) or "-"
        if unit != fmu_unit:
            found.append(f"{where} has unit {unit!r} in the document, {fmu_unit!r} in the FMU")
    return found


@pytest.fixture(scope="module")
def descriptions(fmu_dir):
    return {m: read_model_description(str(fmu_dir / f"{m}.fmu")) for m in MODELS}


@pytest.fixture(scope="module")
def tables():
    return default_tables(DOC.read_text(encoding="utf-8"))


@pytest.mark.parametrize("model", MODELS)
def test_documented_defaults_are_the_fmu_start_values(model, tables, descriptions):
    assert model in tables, f"docs/model.md has no default table for {model}"
    assert mismatches(tables[model], descriptions[model]) == []


@pytest.mark.parametrize("model", MODELS)
def test_every_required_parameter_is_documented(model, tables):
    listed = {name for name, *_ in tables.get(model, [])}
    assert sorted(REQUIRED[model] - listed) == []


def test_a_wrong_value_in_the_document_is_caught(descriptions):
    text = DOC.read_text(encoding="utf-8")
    row = "| `m[1], m[2]` | 0.8, 2.3 | kg |"
    assert row in text
    wrong = default_tables(text.replace(row, "| `m[1], m[2]` | 0.8, 2.4 | kg |"))
    found = mismatches(wrong["FlexibleJointRobot"], descriptions["FlexibleJointRobot"])
    assert len(found) == 1 and "m[2] = 2.4" in found[0]
    wrong = default_tables(text.replace("| `omega` | 0.1 pi | 1/s |", "| `omega` | 0.2 pi | 1/s |", 1))
    assert len(mismatches(wrong["CompositeNNController"], descriptions["CompositeNNController"])) == 1


def test_value_parser():
    assert parse_value("0.1 pi") == 0.1 * math.pi
    assert parse_value("100") == 100.0 and parse_value("1e-3") == 1e-3 and parse_value("false") is False
    with pytest.raises(ValueError):
        parse_value("diag(20, 20)")
