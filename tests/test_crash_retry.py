"""The suite's crash retry (tests/conftest.py): a test whose xdist worker dies runs once more in a
fresh process and the run passes if it does (a test of an xdist group too, whose node id the
controller reports with the group's suffix); a run with any other failure is never retried."""

import os
import shutil
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))

SUITE = '''
import os

import pytest


@pytest.mark.xdist_group("smoke-runs")  # as the suite's own: its node id then ends in "@smoke-runs"
def test_kills_its_worker_once():
    marker = os.environ["MINDJAX_TEST_MARKER"]
    if not os.path.exists(marker):
        open(marker, "w").close()
        os.abort()  # what XLA does to the worker

def test_fine():
    pass
'''

FAILING = '''
def test_really_fails():
    assert 1 == 2
'''

ALWAYS = '''
import os

def test_kills_its_worker_every_time():
    os.abort()
'''


def _run(tmp_path, *files):
    for i, text in enumerate(files):
        (tmp_path / f"test_case{i}.py").write_text(text)
    shutil.copy(os.path.join(HERE, "conftest.py"), tmp_path / "conftest.py")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTEST_", "MINDJAX_TEST_"))}
    env.update(MINDJAX_TEST_MARKER=str(tmp_path / "crashed-once"), MINDJAX_JAX_CACHE=str(tmp_path / "jax_cache"))
    # one worker restart: by default xdist handed the always-crashing test to each new worker, up to
    # 8 restarts (2.5 s of imports each); the retry under test comes after them either way
    out = subprocess.run([sys.executable, "-m", "pytest", "-n", "2", "--dist", "loadgroup", "--max-worker-restart", "1",
                          "-q", "-p", "no:cacheprovider",
                          "--basetemp", str(tmp_path / "base"), "--rootdir", str(tmp_path), str(tmp_path)],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    log = out.stdout + out.stderr
    summary = [line for line in log.splitlines() if " in " in line and ("passed" in line or "failed" in line)]
    return out.returncode, log, summary[-1] if summary else ""  # the outer run's, after the retry's


def test_a_crashed_test_that_passes_on_retry_passes_the_run(tmp_path):
    rc, log, summary = _run(tmp_path, SUITE)
    assert "retrying the 1 test(s) whose worker crashed" in log and "test_kills_its_worker_once" in log, log
    assert "the retry passed" in log, log
    assert rc == 0, log
    assert "1 rerun" in summary and "failed" not in summary, summary


def test_a_test_that_crashes_again_fails_the_run(tmp_path):
    rc, log, _ = _run(tmp_path, SUITE, ALWAYS)
    assert "retrying the 2 test(s)" in log and "the retry failed" in log, log
    assert rc == 1, log


def test_a_run_with_another_failure_is_not_retried(tmp_path):
    rc, log, summary = _run(tmp_path, SUITE, FAILING)
    assert rc == 1, log
    assert "not retried, as 1 other test(s) failed" in log, log
    assert "retrying" not in log and "1 failed" in summary, log
