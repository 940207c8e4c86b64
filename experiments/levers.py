"""`python experiments/levers.py [--budget smoke|cpu|full] [--out DIR] [--data DIR] [--seeds ...]`: see mindjax.experiments.levers."""

from mindjax.cli import enable_compilation_cache
from mindjax.experiments.levers import main

if __name__ == "__main__":
    enable_compilation_cache()
    main()
