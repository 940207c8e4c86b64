"""`python experiments/report.py [--add OUT ...] [--check]`: docs/results.md and README.md's results
table from the committed result files (see mindjax.experiments.report)."""

import sys

from mindjax.experiments.report import main

if __name__ == "__main__":
    sys.exit(main())
