"""The CLI's persistent compilation cache: one directory per process.

A program's cache key holds the cache directory (XLA's autotune folder inside it), so a process
that switched directories half-way would find none of the programs it compiled before. The suite
once did: its CLI tests called `mindjax.cli.main` in-process, which set the worker's directory to
~/.cache/mindjax/jax. The cache JAX had opened stayed where it was, but the keys changed with the
setting, so the fixture run's programs (its updates, rollout, validation) were compiled a second time."""

import subprocess

import jax

import train_helpers as th
from mindjax import enable_compilation_cache

_SHOW = ("import jax; from mindjax import enable_compilation_cache; enable_compilation_cache(); "
         "print(jax.config.jax_compilation_cache_dir)")


def test_a_cache_directory_the_process_has_set_is_kept(monkeypatch, tmp_path):
    before = jax.config.jax_compilation_cache_dir  # the suite's (tests/conftest.py)
    assert before
    monkeypatch.setenv("MINDJAX_JAX_CACHE", str(tmp_path / "elsewhere"))
    try:
        enable_compilation_cache()
        assert jax.config.jax_compilation_cache_dir == before
    finally:
        jax.config.update("jax_compilation_cache_dir", before)


def test_without_one_the_cli_takes_mindjax_jax_cache(tmp_path):
    env = th.subprocess_env(MINDJAX_JAX_CACHE=str(tmp_path / "cache"))
    env.pop("JAX_COMPILATION_CACHE_DIR")
    out = subprocess.run([th.PYTHON, "-c", _SHOW], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == str(tmp_path / "cache")
    # JAX's own variable names a directory the process has set: it is kept
    env["JAX_COMPILATION_CACHE_DIR"] = str(tmp_path / "jax_own")
    out = subprocess.run([th.PYTHON, "-c", _SHOW], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == str(tmp_path / "jax_own")
