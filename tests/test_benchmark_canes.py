"""`benchmarks/canes.py --model JSON`: the cane model's parameters are checked before any work."""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def canes_bench():
    spec = importlib.util.spec_from_file_location("bench_canes", ROOT / "benchmarks" / "canes.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_model_parameters_are_parsed_and_checked(canes_bench, capsys):
    ap = argparse.ArgumentParser()
    assert canes_bench.parse_model(ap, '{"max_diameter_m": 0.03, "dup_share": 1.0}') == \
        {"max_diameter_m": 0.03, "dup_share": 1.0}
    assert canes_bench.parse_model(ap, "{}") == {}
    for bad, why in [("{bad", "not JSON"), ("[0.03]", "JSON object"),
                     ('{"max_diameter": 0.03}', "max_diameter"),
                     ('{"max_diameter_m": 5}', "max_diameter_m must be")]:
        with pytest.raises(SystemExit) as e:
            canes_bench.parse_model(ap, bad)
        assert e.value.code == 2
        assert why in capsys.readouterr().err


def test_a_bad_model_stops_the_run_before_any_file_is_made(canes_bench, tmp_path, capsys):
    work = tmp_path / "work"
    with pytest.raises(SystemExit) as e:
        canes_bench.main(["--work", str(work), "--model", '{"min_cane_m": -1}'])
    assert e.value.code == 2
    assert "min_cane_m" in capsys.readouterr().err
    assert not work.exists()
