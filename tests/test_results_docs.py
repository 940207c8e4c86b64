"""docs/results.md and the README's results table are what the committed result files give
(`python experiments/report.py --check`): a figure typed or left over by hand turns this red.
tests/test_experiments.py checks the same round trip on the smoke runs' results, with a figure
changed on purpose."""

import os
import subprocess
import sys

from mindjax.experiments import report


def test_the_committed_results_pages_are_current():
    root = report.root_of_checkout()
    assert report.stale(root) == [], "run `python experiments/report.py` and commit docs/ and README.md"


def test_the_check_command_exits_zero_on_this_checkout():
    root = report.root_of_checkout()
    got = subprocess.run([sys.executable, os.path.join(root, "experiments", "report.py"), "--check"],
                         capture_output=True, text=True)
    assert got.returncode == 0, got.stderr
