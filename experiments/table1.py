"""`python experiments/table1.py [--budget smoke|cpu|full] [--out DIR] [--data DIR]`: see mindjax.experiments.table1."""

from mindjax.cli import enable_compilation_cache
from mindjax.experiments.table1 import main

if __name__ == "__main__":
    enable_compilation_cache()
    main()
