"""`python experiments/ablation.py [--budget smoke|cpu|full] [--out DIR] [--data DIR]`: see mindjax.experiments.ablation."""

from mindjax import enable_compilation_cache
from mindjax.experiments.ablation import main

if __name__ == "__main__":
    enable_compilation_cache()
    main()
