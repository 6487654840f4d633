"""The one --scans parser (vinedata.scans.select_scans) every per-scan command shares."""

import pytest

from vinedata.errors import VineError
from vinedata.scans import select_scans

IDS = ["a", "b", "c", "d"]


def test_ranges_follow_python_slices():
    assert select_scans(IDS, "1:3") == ["b", "c"]
    assert select_scans(IDS, ":2") == ["a", "b"]
    assert select_scans(IDS, "-1:") == ["d"]
    assert select_scans(IDS, "2:") == ["c", "d"]


def test_lists_keep_their_order_and_all_is_the_default():
    assert select_scans(IDS, "d,a") == ["d", "a"]
    assert select_scans(IDS, ["b", "c"]) == ["b", "c"]
    assert select_scans(IDS, None) == IDS
    assert select_scans(IDS, "") == IDS


@pytest.mark.parametrize("spec, message", [
    ("x:y", "integer bounds"),
    ("e", "no scan"),
    ("a,e", "no scan"),
    ("3:1", "selects no scans"),
    ("10:", "selects no scans"),
])
def test_bad_or_empty_selections_are_one_clear_error(spec, message):
    with pytest.raises(VineError, match=message):
        select_scans(IDS, spec)
