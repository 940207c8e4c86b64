"""`python experiments/mind_vs_pacman.py [--budget smoke|cpu|full] [--out DIR] [--data DIR] [--pretrain RUN] [--seeds ...]`: see mindjax.experiments.mind_vs_pacman."""

from mindjax.cli import enable_compilation_cache
from mindjax.experiments.mind_vs_pacman import main

if __name__ == "__main__":
    enable_compilation_cache()
    main()
