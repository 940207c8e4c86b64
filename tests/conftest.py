"""Test configuration: JAX's persistent compilation cache, shared small fixtures."""

import os
import re

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

# one cache for the whole session, this process's and its children's (tests/train_helpers.py:
# subprocess_env); mindjax.enable_compilation_cache, which the CLI tests call in this process, keeps it
_CACHE = os.path.abspath(os.environ.get("MINDJAX_JAX_CACHE", os.path.join(os.path.dirname(__file__), "..", ".jax_cache")))
os.environ["MINDJAX_JAX_CACHE"] = _CACHE
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

from hypothesis import settings  # noqa: E402

# Property tests draw the same examples on every run by default (CI included, so a red build is
# reproducible); MINDJAX_HYPOTHESIS_PROFILE=random draws fresh examples on every run (more of them),
# for a developer hunting new failures. No per-example deadline: the first call of a jitted function compiles.
settings.register_profile("mindjax", derandomize=True, deadline=None, print_blob=True)
settings.register_profile("random", derandomize=False, deadline=None, print_blob=True, max_examples=200)
settings.load_profile(os.environ.get("MINDJAX_HYPOTHESIS_PROFILE", "mindjax"))


# ----------------------------------------------------------------------------- shared fixtures

import contextlib  # noqa: E402
import fcntl  # noqa: E402
import pathlib  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402

import pytest  # noqa: E402


def _shared_root(tmp_path_factory):
    """A folder every pytest-xdist worker of this session sees (the session's base temp), or the
    one a crash retry (below) was handed, whose fixtures are built already."""
    if os.environ.get(_RETRY_ROOT):
        return pathlib.Path(os.environ[_RETRY_ROOT])
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


@contextlib.contextmanager
def _locked(path):
    with open(str(path) + ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _build_once(tmp_path_factory, name, build):
    """`build(path)` once per test session: the first worker to take the lock builds, the others
    wait and read. A build that failed half-way is removed and tried again by the next taker."""
    out = _shared_root(tmp_path_factory) / name
    done = out.parent / (name + ".built")  # beside it: the dataset folder holds only its own files
    with _locked(out):
        if not done.exists():
            if out.exists():
                shutil.rmtree(out)
            build(out)
            done.touch()
    return out


@pytest.fixture(scope="session")
def tiny(tmp_path_factory):
    """The tiny preset dataset (seed 0), made once per test session (copied from the package) and
    shared by the xdist workers. Tests only read it (copy it to damage it)."""
    from mindjax.data import DatasetError, load_dataset, preset
    from mindjax.data.generate import generate

    def build(out):
        from mindjax.pretrained import SHIPPED_DATA

        # the package ships this very dataset (tests/test_pretrained.py checks, under --slow, that
        # the code generates it byte for byte): a copy costs nothing, its generation about 100 s
        # of the worker that then builds the fixture run; a copy that this code no longer loads (a new
        # dataset format) is generated instead
        try:
            load_dataset(SHIPPED_DATA)
        except (DatasetError, OSError, ValueError):
            generate(str(out), preset("tiny"), seed=0, workers=1, progress=False, overwrite=True)
        else:
            shutil.copytree(SHIPPED_DATA, out)

    return str(_build_once(tmp_path_factory, "mindjax_data_tiny", build))


@pytest.fixture(scope="session")
def ds(tiny):
    """The tiny dataset, loaded (and verified) once per worker: a session fixture, so that the
    modules reading it are not held to one worker (pytest_collection_modifyitems below)."""
    from mindjax.data import load_dataset

    return load_dataset(tiny)


@pytest.fixture(scope="session")
def mind_run(tmp_path_factory, tiny):
    """A run folder of the small `mind` agent where every stage was trained once, in order
    (tests/train_helpers.py: RUN_STEPS, run_overrides), logged at every update. Later tests read
    its metrics and use it as `init_from` for their frozen models; they never write into it."""
    import train_helpers as th

    return str(_build_once(tmp_path_factory, "mindjax_run_mind",
                           lambda out: th.build_run(tiny, out, th.fixture_config())))


# ----------------------------------------------------------------------------- xdist scheduling

# the first to be handed out: the longest chain (the dataset, the fixture run, then the smoke runs
# that read it: tests/test_experiments.py, tests/test_eval_cli.py)
_FIRST_GROUP = "smoke-runs"


def _order(item):
    """0: the smoke runs; 1: tests of no shared fixture; 2: of the dataset; 3: of the fixture run."""
    marker = item.get_closest_marker("xdist_group")
    if marker is not None and marker.args and marker.args[0] == _FIRST_GROUP:
        return 0
    names = set(item.fixturenames)
    return 3 if "mind_run" in names else 2 if names & {"tiny", "ds"} else 1


def pytest_addoption(parser):
    parser.addoption("--slow", action="store_true",
                     help="also run the tests marked slow (the experiments' smoke runs, the benchmark "
                          "scripts' runs): the full suite, about twice the default's time")


def _deselect_slow(config, items):
    """Without --slow, the tests marked slow are deselected (pytest counts them in its summary)."""
    if config.getoption("--slow"):
        return
    slow = [i for i in items if i.get_closest_marker("slow") is not None]
    if slow:
        config.hook.pytest_deselected(items=slow)
        items[:] = [i for i in items if i.get_closest_marker("slow") is None]


def pytest_collection_modifyitems(config, items):
    """The tests of a module with a module-scoped fixture run on one xdist worker (pyproject's
    `--dist loadgroup`): the fixture is then built, and its functions compiled, once, and two
    workers never compile the same program at the same time. Every other test is handed to
    whichever worker is free, in this order (pyproject's --no-loadscope-reorder keeps it): the
    worker that takes the smoke runs first builds the dataset and the fixture run, while the other
    runs the tests that need neither, then those of the dataset; the fixture run's readers come
    last, when it is built, so that no worker waits for it."""
    _deselect_slow(config, items)
    for item in items:
        info = getattr(item, "_fixtureinfo", None)
        defs = info.name2fixturedefs.values() if info is not None else ()
        if any(d[-1].scope == "module" for d in defs if d):
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::", 1)[0]))
    items.sort(key=_order)  # stable: in file order within each class


# ----------------------------------------------------------------------------- crashed workers

# XLA (jaxlib 0.10) now and then aborts the whole process while it serialises a freshly compiled
# program for JAX's persistent cache (compilation_cache.put_executable_and_time ->
# executable.serialize(): "Fatal Python error: Aborted", no message, a different program each
# time; the same program compiled again in a fresh process is written fine). xdist reports the test
# the worker was running as failed, and --dist loadgroup cannot hand it to another worker. So:
# when every failure of a run is such a crash, the crashed tests run once more, in one fresh
# process that reuses this session's built fixtures and the now warm cache, and the run passes only
# if they do. Any other failure is never retried.
_RETRY_ROOT = "MINDJAX_TEST_SHARED_ROOT"
_CRASH = "crashed while running"


_FAILED, _CRASHED = set(), []  # on the controller: the failures, and the crashes held for a retry


@pytest.hookimpl(tryfirst=True)  # before the session and the terminal count it
def pytest_runtest_logreport(report):
    if os.environ.get("PYTEST_XDIST_WORKER") or not report.failed:
        return
    if _CRASH in str(report.longrepr) and not os.environ.get(_RETRY_ROOT):
        # the controller names a test of an xdist group "<node id>@<group>", which pytest cannot select
        nodeid = re.sub(r"@[\w.-]+$", "", report.nodeid)
        if nodeid not in _CRASHED:
            _CRASHED.append(nodeid)
        report.outcome = "rerun"  # its verdict is the retry's, at the session's end
    else:
        _FAILED.add(report.nodeid)


def pytest_report_teststatus(report, config):
    if report.outcome == "rerun":
        return "rerun", "R", "RERUN"


@pytest.hookimpl(trylast=True)  # after xdist has shut its workers down
def pytest_sessionfinish(session, exitstatus):
    cfg, crashed = session.config, list(_CRASHED)
    if os.environ.get("PYTEST_XDIST_WORKER") or not crashed:
        return
    tr = cfg.pluginmanager.get_plugin("terminalreporter")
    say = tr.write_line if tr is not None else print
    if _FAILED:
        say(f"mindjax: not retried, as {len(_FAILED)} other test(s) failed: the {len(crashed)} test(s) whose "
            f"worker crashed: " + ", ".join(crashed))
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
        return
    say(f"mindjax: retrying the {len(crashed)} test(s) whose worker crashed, in a fresh process: "
        + ", ".join(crashed))
    root = str(_shared_root(cfg._tmp_path_factory))
    env = {**os.environ, _RETRY_ROOT: root}
    rc = subprocess.call([sys.executable, "-m", "pytest", "-n", "0", "-q", "-p", "no:cacheprovider",
                          *(["--slow"] if cfg.getoption("--slow") else []),
                          "--rootdir", str(cfg.rootpath), *crashed], cwd=str(cfg.rootpath), env=env)
    say(f"mindjax: the retry {'passed' if rc == 0 else f'failed (exit {rc})'}")
    # the session counted the crash as a failure before the report was marked a rerun
    session.exitstatus = pytest.ExitCode.OK if rc == 0 else pytest.ExitCode.TESTS_FAILED


# ----------------------------------------------------------------------------- where the time goes

# MINDJAX_TEST_COMPILE_LOG=FILE: how much of each test phase (setup, call, teardown) was JAX
# tracing and lowering ("trace") and XLA compilation ("compile"; a persistent-cache hit costs
# none) with the programs that took longest, one JSON line per phase appended to FILE by every
# worker (not their subprocesses): it splits a slow test into compiling and running
_COMPILE_LOG = os.environ.get("MINDJAX_TEST_COMPILE_LOG")
_EVENTS = {"/jax/core/compile/backend_compile_duration": "compile",  # jax._src.dispatch's names
           "/jax/core/compile/jaxpr_trace_duration": "trace",
           "/jax/core/compile/jaxpr_to_mlir_module_duration": "trace"}
_compiled = {"compile": 0.0, "trace": 0.0}
_programs = {}  # the compiled functions' names: seconds


def _on_duration(event, duration, fun_name=None, **_):
    if event in _EVENTS:
        _compiled[_EVENTS[event]] += duration
        if _EVENTS[event] == "compile" and fun_name:
            _programs[fun_name] = _programs.get(fun_name, 0.0) + duration


if _COMPILE_LOG:
    jax.monitoring.register_event_duration_secs_listener(_on_duration)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    yield
    if _COMPILE_LOG:
        import json

        with open(_COMPILE_LOG, "a") as f:
            top = sorted(_programs.items(), key=lambda kv: -kv[1])[:8]
            f.write(json.dumps({"test": item.nodeid, "phase": call.when, "duration": round(call.duration, 3),
                                **{k: round(v, 3) for k, v in _compiled.items()},
                                "programs": {k: round(v, 2) for k, v in top if v >= 0.5}}) + "\n")
        _compiled.update(compile=0.0, trace=0.0)
        _programs.clear()
