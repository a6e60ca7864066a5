"""Fixtures the trainer's tests share: a small dataset written by the Rust recorder.

Set ARMPILOT_BIN to the armpilot binary (CI: target/debug/armpilot); without it the tests
that need a dataset are skipped.
"""

import os
import subprocess

import pytest


@pytest.fixture(scope="session")
def dataset(tmp_path_factory):
    """Three recorded demonstrations of task 4 (seed 5), recorded once for the whole session."""
    binary = os.environ.get("ARMPILOT_BIN")
    if not binary:
        pytest.skip("ARMPILOT_BIN not set")
    d = tmp_path_factory.mktemp("ds") / "demos"
    subprocess.run([binary, "record", "--sim", "--task", "4", "--episodes", "3", "--seed", "5",
                    "--out", str(d)], check=True, capture_output=True)
    return str(d)
