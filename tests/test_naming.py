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
