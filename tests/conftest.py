import jax

# float64 for the physics: steps are nanometres to micrometres on millimetre scales.
jax.config.update("jax_enable_x64", True)

# The files that take minutes run first, so that under `pytest -n 2 --dist loadfile` (the README's
# command) the short files fill the other worker's time instead of one long file running alone at
# the end (about 2 minutes of a 16-minute run were that tail).
HEAVY_FIRST = ("test_engine.py", "test_notebooks.py", "test_reproduce.py", "test_calibration.py", "test_optimize.py",
               "test_objectives.py", "test_sweep.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: file order kept otherwise
