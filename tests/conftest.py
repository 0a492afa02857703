"""Suite-wide set-up: float64, a persistent compilation cache, and the order the files run in.

Two tiers (pyproject.toml): ``python -m pytest -n 2`` runs the fast tier (``addopts`` holds
``-m "not slow"``); ``python -m pytest -n 2 -m ""`` runs everything (``-m ""`` clears the default).
A test is marked ``slow`` when it takes minutes: end-to-end runs of the commands at realistic
size, the notebooks, the large physics samples. Every test file keeps fast tests.
"""

import os

# Equinox's runtime checks (inside diffrax's solves) raise through a host callback, and JAX never
# writes a program with a host callback to its persistent cache: with the checks returning NaN
# instead, the simulator's programs are cached too (test_engine.py's fast tier, run twice: 28 s, then
# 11 s; 2 of its 4 programs cached without it). The simulator runs diffrax with throw=False and
# flags failures by status, so no test depends on the raise. Set before equinox is imported, and
# inherited by the workers and the subprocesses.
os.environ.setdefault("EQX_ON_ERROR", "nan")

import jax  # noqa: E402

# float64 for the physics: steps are nanometres to micrometres on millimetre scales.
jax.config.update("jax_enable_x64", True)

# Compiling dominates the suite's run time: keep every compiled program that took longer than this
# in the persistent cache, so that a second run (and every subprocess the tests start) loads it.
MIN_COMPILE_S = 0.1
DURATIONS_KEY = "msidm/test_seconds"   # per-test run time of the last runs, in pytest's cache
UNKNOWN_SLOW_S, UNKNOWN_S = 60.0, 0.1  # estimates for tests that have not run yet


def _compilation_cache_dir(config):
    """The JAX cache folder: $JAX_COMPILATION_CACHE_DIR if set, else .pytest_cache/d/jax_compilation_cache."""
    path = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    if not path and getattr(config, "cache", None) is not None:
        path = str(config.cache.mkdir("jax_compilation_cache"))
    return path


# Not used here: XLA's legacy CPU emitter (--xla_cpu_use_fusion_emitters=false, which the notebooks
# test uses) compiles about twice as fast, but its batches round differently with the batch width, and
# the sweep's chunk-independence tests (bit-identical results for any chunking) fail under it.
# Nor XLA's --xla_cpu_opt_preset=CPU_OPT_PRESET_FAST_COMPILE: measured 2026-12-24, it compiled the
# simulator's programs no faster (simulate 3.8 s against 4.0 s, its gradient 13.1 s against 13.2 s, the
# engine slower), ran them 13-58 % slower, and changed their results at the solver-tolerance level.


def pytest_configure(config):
    path = _compilation_cache_dir(config)
    if path:
        # the environment too, so that subprocesses (the notebooks, CLI and sweep runs) share the cache
        os.environ["JAX_COMPILATION_CACHE_DIR"] = path
        os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = str(MIN_COMPILE_S)
        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_S)
    # pytest-xdist sorts the files by their number of tests (--loadscope-reorder, its default) under
    # --dist loadfile; the order chosen below (longest first) balances the two workers better.
    if hasattr(config.option, "loadscopereorder"):
        config.option.loadscopereorder = False
    config._msidm_seconds = {}


def _seconds(config):
    cache = getattr(config, "cache", None)
    return cache.get(DURATIONS_KEY, {}) if cache is not None else {}


def pytest_collection_modifyitems(config, items):
    """Files in decreasing order of their expected run time (the sum of their selected tests' last run
    times, from pytest's cache; a test not run before counts 60 s if marked slow, else 0.1 s), so that
    under ``--dist loadfile`` the long files start first and the short ones fill the workers' tails."""
    last = _seconds(config)
    per_file = {}
    for item in items:
        guess = UNKNOWN_SLOW_S if item.get_closest_marker("slow") else UNKNOWN_S
        per_file[item.path] = per_file.get(item.path, 0.0) + last.get(item.nodeid, guess)
    items.sort(key=lambda item: -per_file[item.path])  # stable: the order inside a file is kept


def pytest_runtest_logreport(report):
    # setup + call + teardown: a module fixture's cost lands on the first test that uses it
    seconds = getattr(_CONFIG, "_msidm_seconds", None) if _CONFIG is not None else None
    if seconds is not None:
        seconds[report.nodeid] = seconds.get(report.nodeid, 0.0) + report.duration


_CONFIG = None


def pytest_sessionstart(session):
    global _CONFIG
    _CONFIG = session.config


def pytest_sessionfinish(session):
    config = session.config
    if hasattr(config, "workerinput") or getattr(config, "cache", None) is None:
        return  # the xdist controller (or a plain run) records the times it received
    seen = getattr(config, "_msidm_seconds", {})
    if seen:
        config.cache.set(DURATIONS_KEY, {**_seconds(config), **{k: round(v, 3) for k, v in seen.items()}})
