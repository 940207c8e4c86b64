"""mindjax: MIND (Mental Imagery eNhanceD Embodied QA) in JAX/Flax over MuJoCo-MJX houses."""

__version__ = "0.1.0"
