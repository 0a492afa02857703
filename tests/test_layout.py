"""The package's layers: a light ``import msidm_jax`` and an import graph without upward edges or cycles."""

from __future__ import annotations

import ast
import json
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import msidm_jax as mj

PACKAGE = Path(mj.__file__).resolve().parent
REPO = PACKAGE.parent
HEAVY = ("xarray", "netCDF4", "matplotlib", "optax", "tqdm", "tomllib",
         "msidm_jax.sweep", "msidm_jax.optimize", "msidm_jax.cli")
PHYSICS = ("_params", "_magnetics", "_friction", "_drive", "_mechanics", "_simulate", "_closed_form",
           "_dynamics", "_engine", "_metrics", "_winding")
APPLICATION = ("sweep", "optimize", "cli")


def test_import_is_light_and_the_lazy_names_resolve():
    code = f"import json, sys, msidm_jax; print(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout) == []
    from msidm_jax import optimize, sweep

    assert mj.run_sweep is sweep.run_sweep and mj.run_problem is optimize.run_problem
    assert mj.Envelope is optimize.Envelope and optimize.ConfigError is mj.ConfigError
    assert issubclass(mj.SweepConfigError, mj.ConfigError)
    assert {"run_sweep", "optimize", "Envelope"} <= set(dir(mj))


def _modules():
    """{dotted module name: source path} of every module in the package."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _imports(name, path, modules):
    """Package modules that ``name`` imports anywhere in its source (function-level imports included)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package
            for _ in range(node.level - 1):
                base = base.rpartition(".")[0]
            base = (f"{base}.{node.module}" if node.module else base) if node.level else node.module
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in modules:  # msidm_jax.sweep.config.X -> msidm_jax.sweep.config
                t = t.rpartition(".")[0]
            if t and t != name:
                found.add(t)
    return found


def _unit(module):
    """The layer unit of a module: its top-level module or subpackage (``msidm_jax.sweep``)."""
    parts = module.split(".")
    return ".".join(parts[:2])


def _cycle(graph):
    """One cycle of a {node: set(nodes)} graph as a list, or None."""
    state = {}

    def visit(n, stack):
        state[n] = 1
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in state:
                found = visit(m, stack + [m])
                if found:
                    return found
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state:
            found = visit(n, [n])
            if found:
                return found
    return None


def test_import_graph_has_layers_and_no_cycles():
    modules = _modules()
    graph = {name: _imports(name, path, modules) for name, path in modules.items()}
    assert "msidm_jax.sweep.engine" in graph and "msidm_jax.cli.optimize" in graph
    top = "msidm_jax"
    for name, deps in graph.items():
        units = {_unit(d) for d in deps}
        short = name.split(".")[1] if name != top else ""
        if short in PHYSICS or name == f"{top}._validation":
            assert not units & {f"{top}.{a}" for a in APPLICATION + ("objectives",)}, (name, deps)
        if name == f"{top}._validation":
            assert not deps, deps  # the bottom layer
        if short != "cli":
            assert f"{top}.cli" not in units, (name, deps)  # only the entry point imports the CLI
        if name != top:
            assert top not in deps, (name, "imports the package facade")
        if short == "sweep" and not name.endswith(".engine"):
            assert f"{top}._engine" not in deps, (name, "only sweep/engine.py talks to the batch engine")
    # Between units (top-level modules and subpackages), and inside each subpackage, no cycles.
    units = {}
    for name, deps in graph.items():
        if name != top:
            units.setdefault(_unit(name), set()).update(_unit(d) for d in deps if _unit(d) != _unit(name))
    assert _cycle(units) is None, _cycle(units)
    for package in APPLICATION:
        inner = {n: {d for d in deps if d.startswith(f"{top}.{package}.")}
                 for n, deps in graph.items() if n.startswith(f"{top}.{package}.")}
        assert _cycle(inner) is None, _cycle(inner)


def test_the_console_script_is_the_cli_entry_point(capsys):
    """pyproject's [project.scripts] target resolves to a function that takes argv and returns the
    exit status the console-script wrapper passes to sys.exit (0 for a listing, 2 for a user error)."""
    import importlib

    scripts = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
    module, _, attr = scripts["msidm"].partition(":")
    entry = getattr(importlib.import_module(module), attr)
    assert entry(["params", "--json"]) == 0
    assert {"mechanics.slider_mass", "coil.turns"} <= {r["name"] for r in json.loads(capsys.readouterr().out)}
    assert entry(["simulate", "--set", "rod.length=-1"]) == 2
    assert "rod.length" in capsys.readouterr().err


def test_the_physics_is_written_once():
    """The equations of motion live in _dynamics.rhs, the LuGre law in _friction: both drivers
    (the adaptive simulator and the batch engine) call rhs and restate none of it."""
    friction_fields = ("bristle_stiffness", "bristle_damping", "stribeck_velocity", "mu_static", "mu_coulomb",
                       "viscous", "prestress_stiffness", "rod_damping", "counter_mass_damping")
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).as_posix()
        if rel in ("_params.py", "_friction.py", "_mechanics.py", "objectives.py"):
            continue  # definitions, the constitutive laws, and objectives' list of variable names
        tree = ast.parse(path.read_text())
        used = {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
        assert not used & set(friction_fields), (rel, used & set(friction_fields))
    # The winding model lives in _winding: no other module restates copper's resistivity or its
    # temperature coefficient, or lays turns into a window.
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).as_posix()
        if rel != "_winding.py":
            text = path.read_text()
            assert "1.724" not in text and "0.00393" not in text and "packing *" not in text, rel
    for driver in ("_simulate.py", "_engine.py"):
        tree = ast.parse((PACKAGE / driver).read_text())
        imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module == "_dynamics"
                    for a in n.names}
        assert "rhs" in imported, driver
        calls = {n.func.id for n in ast.walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)}
        assert not calls & {"internal_force", "law", "stribeck", "langevin", "magnetization"}, (driver, calls)


def test_every_third_party_import_is_declared():
    """A module the package imports from outside the standard library is a declared dependency
    (optimistix once arrived only through diffrax), or of the optional extra ``uq`` (blackjax and
    arviz, imported only by ``msidm calibrate --sampler nuts``)."""
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    declared = {d.split(">")[0].split("=")[0].split("<")[0].strip().lower().replace("-", "_")
                for d in project["dependencies"] + project["optional-dependencies"]["uq"]}
    imported = set()
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                imported |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                imported.add(node.module.split(".")[0])
    third_party = {m for m in imported if m not in sys.stdlib_module_names and m != "msidm_jax"}
    assert third_party, "no third-party import found: the scan is broken"
    missing = {m for m in third_party if m.lower() not in declared}
    assert not missing, f"imported but not declared in pyproject.toml: {sorted(missing)}"


def _texts():
    paths = [*PACKAGE.rglob("*.py"), *(REPO / "docs").glob("*.md"), REPO / "README.md",
             *(REPO / "notebooks").glob("*.py"), *(REPO / "benchmarks").glob("*.py")]
    return {p.relative_to(REPO).as_posix(): p.read_text() for p in paths}


def test_cited_modules_names_and_test_files_exist():
    """Every ``_module.name`` and every module or test file the code and docs cite exists (the
    docstrings once cited tests/test_dynamics.py and _dynamics.ForceTable, which did not)."""
    import importlib

    modules = {p.stem for p in PACKAGE.glob("_*.py")}           # their names are checked too
    files = {p.stem for p in PACKAGE.rglob("_*.py")} | {"_batch"}  # _batch.py: the old engine, cited as removed
    bad, seen = [], 0
    for where, text in _texts().items():
        for mod, name in re.findall(r"(?<![\w.])(_[a-z]+[a-z_]*)\.([A-Za-z_][A-Za-z0-9_]*)", text):
            if name == "py":
                seen += 1
                if mod not in files:
                    bad.append(f"{where}: {mod}.py")
            elif mod in modules:
                seen += 1
                if not hasattr(importlib.import_module(f"msidm_jax.{mod}"), name):
                    bad.append(f"{where}: {mod}.{name}")
        for test in re.findall(r"tests/(test_\w+\.py)", text):
            seen += 1
            if not (REPO / "tests" / test).exists():
                bad.append(f"{where}: tests/{test}")
    assert seen > 50, "the scan found too few citations: the patterns are broken"
    assert not bad, bad


def test_result_codes_are_named_not_written_as_numbers():
    """No ``status == 3`` in the package: result codes are compared through their names (_metrics, _load)."""
    bad = []
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Compare):
                sides = [node.left, *node.comparators]
                names = [ast.unparse(s) for s in sides if not isinstance(s, ast.Constant)]
                ints = [s.value for s in sides if isinstance(s, ast.Constant) and type(s.value) is int]
                if ints and any("status" in n.lower() for n in names) and set(ints) - {0}:
                    bad.append(f"{path.relative_to(REPO)}:{node.lineno}: {ast.unparse(node)}")
    assert not bad, bad
