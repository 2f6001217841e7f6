"""The eq. 3 tip study against its golden summary (provenance: tests/data/golden/README.md)."""

import json
from pathlib import Path

import numpy as np
import pytest

from studies.cli import main

pytestmark = pytest.mark.slow  # a whole --rule paper study through the command line

GOLDEN = Path(__file__).parent / "data" / "golden" / "paper_tip.json"


def assert_close(actual, expected, where=""):
    if isinstance(expected, dict):
        assert set(actual) == set(expected), where
        for key in expected:
            assert_close(actual[key], expected[key], f"{where}.{key}")
    elif isinstance(expected, list) and expected and not isinstance(expected[0], (str, bool)):
        np.testing.assert_allclose(np.array(actual, dtype=float), np.array(expected, dtype=float), rtol=1e-10, atol=1e-12, err_msg=where)
    elif isinstance(expected, float):
        np.testing.assert_allclose(actual, expected, rtol=1e-10, atol=1e-12, err_msg=where)
    else:
        assert actual == expected, where


def test_the_paper_rule_gives_its_golden_summary(tmp_path):
    assert main(["study", "tip", "--rule", "paper+limits=false", "--seed", "3", "--runs", "4", "--iterations", "40", "--no-rrd", "--no-figures", "--quiet",
                 "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    golden = json.loads(GOLDEN.read_text())
    assert_close({key: summary[key] for key in golden}, golden)
