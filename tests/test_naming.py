"""The FMI names every layer shares (cosim.fmi.naming)."""
import pytest

from cosim.fmi import naming


def test_binary_paths_of_both_versions():
    assert naming.binary_path(2, "Plant") == "binaries/linux64/Plant.so"
    assert naming.binary_path(3, "Plant", "_pythonfmu3") == "binaries/x86_64-linux/Plant_pythonfmu3.so"
    with pytest.raises(ValueError, match="FMI version 4"):
        naming.platform_folder(4)


def test_element_names_are_row_major_from_one():
    assert naming.element_names("q", [2]) == ["q[1]", "q[2]"]
    assert naming.element_names("A", [2, 3])[:4] == ["A[1,1]", "A[1,2]", "A[1,3]", "A[2,1]"]
    assert naming.element_names("x", []) == ["x"]
    for name in naming.element_names("A", [3, 2]):
        base, index = naming.split_element(name)
        assert naming.element_name(base, index) == name
    assert naming.split_element("time") is None


def test_every_type_group_round_trips():
    for group, fmi3 in naming.FMI3_TYPE.items():
        assert naming.TYPE_GROUP[fmi3] == group
    assert naming.TYPE_GROUP["Binary"] is None


def test_a_port_names_its_elements_as_the_fmi2_table_does():
    from types import SimpleNamespace

    def scalar(name, causality="input", unit="rad"):
        return SimpleNamespace(name=name, type="Real", causality=causality, variability="continuous", unit=unit,
                               min=None, max=None, strict_min=False, description=f"{name}, joint 1")

    table = [scalar("q[1]"), scalar("q[2]"), scalar("dq[1]", unit="rad/s"), scalar("a.b[1]"), scalar("x[1]"),
             scalar("x[2]", causality="output")]
    ports = naming.layout(table)
    assert [p.element_names() for p in ports] == [["time"], ["q[1]", "q[2]"], ["dq[1]"], ["a.b[1]"], ["x[1]"],
                                                  ["x[2]"]]
    assert [p.type for p in ports] == ["Float64"] * 6
    # an array's description drops the per-element tail, a scalar's keeps it
    assert naming.port_description(table, ports[1]) == "q[1]"
    assert naming.port_description(table, ports[3]) == "a.b[1], joint 1"
