"""`python experiments/fewshot.py [--budget smoke|cpu|full] [--out DIR] [--data DIR]`: see mindjax.experiments.fewshot."""

from mindjax import enable_compilation_cache
from mindjax.experiments.fewshot import main

if __name__ == "__main__":
    enable_compilation_cache()
    main()
