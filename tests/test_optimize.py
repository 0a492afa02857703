"""Optimizer: feasible-by-construction reparametrization, config validation, CLI end to end."""

import dataclasses
import glob
import json
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import msidm_jax as mj
from msidm_jax import cli
from msidm_jax import objectives as ob
from msidm_jax import optimize as op

from pathhelpers import unwritable_folder

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIGS = sorted(glob.glob(os.path.join(ROOT, "configs", "optimize", "*.toml")))

TINY = """
[problem]
name = "tiny"
description = "maximize the step at 4 A over two variables"
[variables]
"coil.turns" = [400.0, 2000.0]
"mechanics.counter_mass" = [0.1, 0.8]
[[objective]]
metric = "step"
current = 4.0
goal = "maximize"
[fidelity]
n_cycles = 2
[verify]
n_cycles = 3
n_transient = 1
rtol = 1e-10
[optimizer]
steps = 3
starts = 2
learning_rate = 0.3
"""


def test_shipped_configs_parse():
    names = [os.path.basename(p) for p in CONFIGS]
    assert len(names) >= 4 and any(n.startswith("d_") for n in names)
    for path in CONFIGS:
        p = op.load_config(path)
        assert p.variables and p.objectives
        u0, w = op.start_points(p)
        assert u0.shape[1] == len(p.variables) and w.shape == (u0.shape[0], len(p.objectives))
        if p.pareto_weights is not None:
            assert u0.shape[0] == len(p.pareto_weights) * p.starts
        # the ready problems vary the calibrated device's dimensions (turns and masses follow)
        assert p.baseline.winding.mode == "geometry" and p.baseline.amplifier.mode == "current"
    stall = op.load_config([c for c in CONFIGS if os.path.basename(c).startswith("e_")][0])
    from msidm_jax.optimize import report

    assert op.term_label(stall.objectives[0]) == "maximize stall load (N) at 4 A, 10 Hz"
    assert report.term_unit(stall.objectives[0]) == "N"


# winding.mode 'given': turns and masses are variables (the shipped configs use 'geometry', tested below).
GIVEN = """
[problem]
name = "given"
description = "the nine variables of winding.mode 'given'"
[variables]
"coil.turns" = [200.0, 4000.0]
"coil.field_area" = [60e-6, 900e-6]
"coil.return_permeability" = [1.0, 2000.0]
"rod.diameter" = [4e-3, 16e-3]
"rod.length" = [0.03, 0.15]
"mechanics.counter_mass" = [0.05, 1.5]
"mechanics.slider_mass" = [0.3, 3.0]
"mechanics.prestress_stiffness" = [1e4, 1e8]
"mechanics.rod_damping" = [20.0, 1e4]
[[objective]]
metric = "step"
current = 0.4
goal = "minimize"
"""


@pytest.mark.parametrize("limits", [{}, {"max_total_mass": 1.2, "length": 0.15, "diameter": 0.03}])
def test_every_u_maps_to_a_feasible_design(limits):
    p = op.parse_config(__import__("tomllib").loads(GIVEN), "given.toml")
    p = dataclasses.replace(p, envelope=dataclasses.replace(p.envelope, **limits))
    u = 4.0 * jax.random.normal(jax.random.PRNGKey(0), (400, len(p.variables)))

    def geometry(uu):
        d, vals = op.to_design(p, uu)
        g = op.envelope_usage({n: mj.get_param(d, n) for n in op.CONSTRAINED_ORDER}, p.envelope, d.winding)
        return g, vals

    g, vals = jax.jit(jax.vmap(geometry))(u)
    for name, viol in g.items():
        assert float(jnp.max(viol)) <= 1e-12 * max(1.0, p.envelope.area), name
    for v in p.variables:
        x = np.asarray(vals[v.name])
        assert np.all(x >= v.lo * (1 - 1e-12)) and np.all(x <= v.hi * (1 + 1e-12)), v.name
        assert np.all(np.isfinite(x))
    # Positive masses and stiffness (log-sigmoid of positive bounds).
    assert np.all(np.asarray(vals["mechanics.counter_mass"]) > 0)
    assert np.all(np.asarray(vals["mechanics.prestress_stiffness"]) > 0)


def test_round_trip_and_baseline_start():
    p = op.parse_config(__import__("tomllib").loads(TINY), "tiny.toml")
    u = op.from_design(p, p.baseline)
    d, vals = op.to_design(p, jnp.asarray(u))
    assert float(vals["coil.turns"]) == pytest.approx(880.0, rel=1e-9)
    assert float(vals["mechanics.counter_mass"]) == pytest.approx(0.31, rel=1e-9)
    u2 = op.from_design(p, d)
    np.testing.assert_allclose(u2, u, rtol=1e-9)


def _bad(tmp_path, text, name="bad.toml"):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(op.ConfigError) as exc:
        op.load_config(str(path))
    msg = str(exc.value)
    assert str(path) in msg
    return msg


@pytest.mark.parametrize("edit, key, fragment", [
    (lambda t: t.replace("[400.0, 2000.0]", "[400.0, 2e7]"), "variables.coil.turns[1]", "allowed range"),
    (lambda t: t.replace("[400.0, 2000.0]", "[2000.0, 400.0]"), "variables.coil.turns", "below upper bound"),
    (lambda t: t.replace('"coil.turns"', '"coil.turnz"'), "variables.coil.turnz", "unknown key"),
    (lambda t: t.replace('goal = "maximize"', 'goal = "maximise"'), "objective[0].goal", "not allowed"),
    (lambda t: t.replace('metric = "step"', 'metric = "stepp"'), "objective[0].metric", "not allowed"),
    (lambda t: t.replace("current = 4.0", "current = 12.0"), "objective[0].current", "allowed range [0, 4]"),
    (lambda t: t.replace("[problem]", '[baseline.set]\n"drive.current_max" = 1.5\n[problem]')
     + "\n[limits]\namplifier_current = 2.0\n", "objective[0].current", "allowed range [0, 2]"),
    (lambda t: t.replace("steps = 3", "steps = -3"), "optimizer.steps", "allowed range"),
    (lambda t: t.replace("starts = 2", "starts = 2.5"), "optimizer.starts", "not an integer"),
    (lambda t: t + '\n[envelope]\nlength = 0.05\n', "envelope", "infeasible"),
    (lambda t: t + '\n[envelope]\nlenght = 0.2\n', "envelope.lenght", "unknown key"),
    (lambda t: t + '\n[typo]\nx = 1\n', "(top level).typo", "unknown key"),
    (lambda t: t.replace('[problem]', '[baseline]\npreset = "nope"\n[problem]'), "baseline.preset", "unknown preset"),
    (lambda t: t.replace('[problem]', '[baseline.set]\n"mechanics.slider_mass" = -1.0\n[problem]'),
     "baseline.set", "outside the allowed range"),
    (lambda t: t.replace('goal = "maximize"', 'goal = "target"'), "objective[0].target", "missing"),
    (lambda t: t.replace('[fidelity]\nn_cycles = 2', '[fidelity]\nn_cycles = 1'), "fidelity.n_cycles", "must exceed"),
    (lambda t: t.replace('metric = "step"', 'metric = "current"'), "objective", "drive.current_max"),
    (lambda t: t + '\n[[constraint]]\nmetric = "step"\ncurrent = 0.4\n', "constraint[0]", "min and/or max"),
])
def test_bad_configs_fail_with_file_key_and_range(tmp_path, edit, key, fragment):
    msg = _bad(tmp_path, edit(TINY))
    assert key in msg and fragment in msg, msg


def test_not_toml_and_cli_exit_status(tmp_path, capsys):
    path = tmp_path / "broken.toml"
    path.write_text("[problem\nname = 1")
    assert cli.main(["optimize", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "broken.toml" in err and "not valid TOML" in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()  # failed before any computation


@pytest.mark.parametrize("edit, key", [
    (lambda t: t.replace('name = "tiny"', "name = 1"), "problem.name"),
    (lambda t: t.replace('description = "maximize', 'description = ["maximize').replace('variables"', 'variables"]'),
     "problem.description"),
    (lambda t: t.replace('goal = "maximize"', 'goal = "maximize"\nlabel = 3'), "objective[0].label"),
])
def test_text_values_must_be_strings(tmp_path, edit, key):
    """Names, descriptions and labels go into file names, tables and plot titles: other types are errors."""
    msg = _bad(tmp_path, edit(TINY))
    assert key in msg and "is not a string" in msg, msg


PARETO = TINY.replace('goal = "maximize"\n', 'goal = "maximize"\n[[objective]]\nmetric = "resolution"\n'
                      'current = 0.4\ngoal = "minimize"\n') + "\n[pareto]\nweights = [0.0, 1.0]\n"


@pytest.mark.slow  # the whole `msidm optimize` command with its verification, on a two-weight Pareto run
def test_cli_optimize_end_to_end(tmp_path, capsys):
    """One run of the command covers a single objective and the Pareto files: weight 1 puts all of it on
    objective 0 (maximize the step at 4 A), weight 0 all on the resolution at 0.4 A."""
    cfg = tmp_path / "pareto.toml"
    cfg.write_text(PARETO)
    out = tmp_path / "out"
    rc = cli.main(["optimize", str(cfg), "--out", str(out), "--quiet"])
    files = set(os.listdir(out))
    assert {"summary.json", "parameters.csv", "metrics.md", "history.csv", "history.png", "pareto.csv",
            "pareto.png"} <= files
    s = json.loads((out / "summary.json").read_text())
    # three Adam steps do not bring the designs back inside every enforced validity limit (more turns
    # of the paper preset's wire overfill the coil window): the run says so, exit 5 (README)
    broken = sorted({n for o in s["optimized"] for n in o["limits"]["broken"]})
    assert rc == (5 if broken else 0), (rc, broken)
    err = capsys.readouterr().err
    assert all(n in err for n in broken), err
    assert [o["weights"][0] for o in s["optimized"]] == [0.0, 1.0]
    base, opt = s["baseline"], s["optimized"][1]
    label = "maximize step at 4 A"
    # Verified (rtol 1e-10) step improved; maximizing pushes turns and counter mass up.
    assert opt["terms"][label] > base["terms"][label] > 0
    assert opt["metrics"]["status"] == 0
    assert opt["optimizer_terms"][label] == pytest.approx(opt["terms"][label], rel=0.05)
    rows = [r.split(",") for r in (out / "parameters.csv").read_text().splitlines()]
    assert rows[0] == ["name", "baseline", "optimized_w=0", "optimized_w=1", "unit", "lower_bound", "upper_bound"]
    assert any(r[:2] == ["coil.turns", "880"] for r in rows)
    for row in rows[1:]:  # every design's parameters, as verified
        for k, o in enumerate(s["optimized"]):
            assert float(row[2 + k]) == pytest.approx(o["parameters"][row[0]], rel=1e-9), (row, k)
    hist = (out / "history.csv").read_text().splitlines()
    assert len(hist) == 1 + 4 * 2 * 2  # (steps + 1) iterations x 2 starts x 2 weights
    md = (out / "metrics.md").read_text()
    assert "| quantity | baseline | w=0 | w=1 |" in md
    assert "## Build sheet" in md and "| turns (whole) / turns that fit | 880 / " in md
    assert math.isfinite(s["seconds"])
    # The coil as wound (msidm_jax._winding) for both designs: the paper's 880 turns on its Phi 8 mm
    # rod, a Phi 16.73 mm winding, 3.24 ohm of wire, 17.3 W at the 0-4 A saw-tooth; more turns, more copper.
    bc, oc = base["coil"], opt["coil"]
    assert bc["turns"] == 880 and bc["outer_diameter"] == pytest.approx(16.73e-3, abs=0.01e-3)
    assert bc["slider_outer_diameter"] == pytest.approx(bc["outer_diameter"] + 2 * (0.1e-3 + 2e-3), rel=1e-12)
    assert bc["wire_resistance"] == pytest.approx(3.244, abs=1e-3) and bc["power"] == pytest.approx(17.30, abs=0.01)
    assert oc["turns"] == pytest.approx(opt["parameters"]["coil.turns"], rel=1e-12)
    assert (oc["copper_mass"] > bc["copper_mass"]) == (oc["turns"] > 880)
    assert bc["slider_outer_diameter"] <= 0.040 and oc["slider_outer_diameter"] <= 0.040 * (1 + 1e-12)
    assert "| coil/mass copper mass (kg) |" in md and "| envelope outer_diameter (<= 0 feasible) |" in md


def test_verification_cache_keys_on_the_amplifier_current(monkeypatch):
    """The compiled verification function uses the amplifier limit (current_for_step's upper bracket):
    two problems differing only there must not share it."""
    from msidm_jax.optimize import run as op_run

    monkeypatch.setattr(op_run, "_VERIFY_CACHE", {})
    monkeypatch.setattr(op_run, "metric_value", lambda term, design, fidelity, amplifier=4.0: jnp.asarray(amplifier))
    p = op.parse_config(__import__("tomllib").loads(TINY), "tiny.toml")
    assert op.verify_terms(dataclasses.replace(p, amplifier_current=5.0), p.baseline) == [5.0]
    assert op.verify_terms(dataclasses.replace(p, amplifier_current=4.5), p.baseline) == [4.5]


def _no_optimization(*args, **kwargs):
    raise RuntimeError("the optimization ran before the outputs were checked")


@pytest.mark.parametrize("case", ["unwritable folder", "output name taken by a folder"])
def test_optimize_checks_its_outputs_before_computing(tmp_path, capsys, monkeypatch, case):
    from msidm_jax.optimize import run as op_run

    monkeypatch.setattr(op_run, "run_adam", _no_optimization)
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY)
    if case == "unwritable folder":
        out = unwritable_folder(tmp_path)
        named = out
    else:
        out = tmp_path / "out"
        (out / "history.png").mkdir(parents=True)
        named = out / "history.png"
    assert cli.main(["optimize", str(cfg), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("msidm: error: ") and err.count("\n") == 1 and str(named) in err, err


GEOMETRY = """
[problem]
name = "buildable"
[baseline]
preset = "paper"
[baseline.set]
"winding.mode" = "geometry"
[variables]
"rod.diameter" = [4e-3, 14e-3]
"rod.length" = [0.03, 0.15]
"coil.field_area" = [60e-6, 900e-6]
"winding.wire_diameter" = [0.1e-3, 1.0e-3]
"housing.inner_diameter" = [10e-3, 36e-3]
"housing.outer_diameter" = [20e-3, 60e-3]
"housing.length" = [0.03, 0.16]
"counter.length" = [0.005, 0.1]
[[objective]]
metric = "step"
current = 4.0
goal = "maximize"
"""


def test_geometry_mode_every_u_is_a_buildable_design():
    """winding.mode 'geometry': turns, resistance and masses follow the dimensions; every u maps to
    dimensions inside the envelope with a window that holds a turn, continuous turns while optimizing
    and whole turns in the verified design."""
    import tomllib


    p = op.parse_config(tomllib.loads(GEOMETRY), "g.toml")
    assert p.baseline.winding.mode == "geometry" and float(p.baseline.coil.turns) == 889.0
    u = 4.0 * jax.random.normal(jax.random.PRNGKey(1), (300, len(p.variables)))

    def geometry(uu):
        d, vals = op.to_design(p, uu)
        g = op.envelope_usage({n: mj.get_param(d, n) for n in op.CONSTRAINED_ORDER}, p.envelope, d.winding)
        budget = mj.mass_budget(d)
        return g, vals, d.coil.turns, d.mechanics.slider_mass - budget.slider, mj.turns_that_fit(d, whole=False)

    g, vals, turns, dm, fit = jax.jit(jax.vmap(geometry))(u)
    for name, viol in g.items():
        assert float(jnp.max(viol)) <= 1e-12, name
    assert float(jnp.max(jnp.abs(dm))) < 1e-12  # the slider's mass is its budget
    np.testing.assert_allclose(turns, fit, rtol=1e-12)  # continuous turns during the search
    assert float(jnp.min(turns)) > 0
    for v in p.variables:
        x = np.asarray(vals[v.name])
        assert np.all(x >= v.lo * (1 - 1e-12)) and np.all(x <= v.hi * (1 + 1e-12)), v.name
    assert float(jnp.max(vals["housing.outer_diameter"])) <= 0.040 * (1 + 1e-12)  # the envelope's diameter
    d = p.whole(op.to_design(p, u[0])[0])
    assert float(d.coil.turns) == math.floor(float(turns[0]))
    # as built: the two IEC 60317 wires around the optimizer's diameter, grade-1 enamel, whole turns
    built = p.as_built(op.to_design(p, u[0])[0])
    wire = float(vals["winding.wire_diameter"][0])
    assert len(built) == 2
    lo, hi = (float(b.winding.wire_diameter) for b in built)
    assert lo <= wire <= hi and hi / lo < 1.3
    for b in built:
        n = float(b.winding.wire_diameter)
        assert any(abs(n - s) < 1e-12 for s in mj.IEC60317)
        assert float(b.winding.insulation_build) == pytest.approx(mj.iec60317_wire(n, 1)[1], abs=1e-12)
        assert float(b.coil.turns) == math.floor(float(mj.turns_that_fit(b, whole=False)))
    # The derived quantities are not variables in this mode; the geometry ones only in this mode.
    with pytest.raises(op.ConfigError, match="follows from the winding"):
        op.parse_config(tomllib.loads(GEOMETRY.replace('"counter.length"', '"coil.turns" = [100.0, 900.0]\n#')),
                        "g.toml")
    with pytest.raises(op.ConfigError, match="only with the baseline in winding.mode = 'geometry'"):
        op.parse_config(tomllib.loads(GEOMETRY.replace('"winding.mode" = "geometry"', "")), "g.toml")


def test_loss_simulates_each_distinct_metric_once(monkeypatch):
    """Problem (a): the objective step at 0.4 A, the constraints at 4 A and (again) 0.4 A, and the
    validity limits at the design's own drive (4 A, 10 Hz) take two simulations, not four: the limits'
    run gives the 4 A step, and the repeated 0.4 A term reuses the objective's value."""
    from types import SimpleNamespace

    from msidm_jax.optimize import problem as pm

    p = op.load_config([c for c in CONFIGS if os.path.basename(c).startswith("a_")][0])
    calls = []

    def fake_run(design, fidelity, *, track_tension=False):
        i = design.drive.current_max
        calls.append((float(i), float(design.drive.frequency), track_tension))
        return SimpleNamespace(steady_step=i * 1e-6, preload_needed=100.0 * i, compression_peak=10.0 * i)

    monkeypatch.setattr(ob, "run", fake_run)
    u0, w = op.start_points(p)
    loss, aux = pm.loss_terms(p, u0[0], w[0])
    assert sorted(calls) == [(0.4, 10.0, False), (4.0, 10.0, True)]
    np.testing.assert_allclose(aux["objectives"], [0.4e-6])
    np.testing.assert_allclose(aux["constraints"], [4e-6, 0.4e-6])
    assert aux["limits"].shape == (len(p.validity),) and np.isfinite(float(loss))
    # a term at another drive is its own simulation; "resolution" is the step at 0.4 A
    assert pm._term_key(pm.Term("resolution", current=0.4, frequency=10.0)) == pm._term_key(
        pm.Term("step", current=0.4, frequency=10.0))
    assert pm.at_own_drive(p, pm.Term("step", current=4.0, frequency=10.0))
    assert not pm.at_own_drive(p, pm.Term("step", current=4.0, frequency=50.0))


# TINY without the validity run, with a constraint at 0.4 A: two drive points besides the own one
TWO_DRIVES = TINY.replace("[fidelity]", '[limits]\nvalidity = false\n[[constraint]]\nmetric = "step"\ncurrent = 0.4\n'
                                        'min = 5e-7\n[fidelity]')


def test_drive_points_share_one_traced_simulation(monkeypatch):
    """Without the validity run, the step terms at two drive points and a speed at one of them are one
    simulation traced once (mapped over the points), and each value is its own point's."""
    import tomllib
    from types import SimpleNamespace

    from msidm_jax.optimize import problem as pm

    text = TWO_DRIVES.replace("[fidelity]", '[[constraint]]\nmetric = "speed"\ncurrent = 4.0\nmin = 1e-5\n[fidelity]')
    p = op.parse_config(tomllib.loads(text), "t.toml")
    traced = []

    def fake_run(design, fidelity, *, track_tension=False):
        traced.append(track_tension)
        i, f = design.drive.current_max, design.drive.frequency
        return SimpleNamespace(steady_step=i * 1e-6 + f * 1e-9)

    monkeypatch.setattr(ob, "run", fake_run)
    obj, con, ratios = pm.design_values(p, p.baseline, p.fidelity)
    assert traced == [False] and ratios.shape == (0,)
    f = float(p.baseline.drive.frequency)
    np.testing.assert_allclose(obj, [4e-6 + f * 1e-9], rtol=1e-12)
    np.testing.assert_allclose(con, [0.4e-6 + f * 1e-9, (4e-6 + f * 1e-9) * f], rtol=1e-12)


def test_mapped_drive_points_are_the_single_runs():
    """The mapped simulation of two drive points gives each point's step as a run of its own."""
    import tomllib

    from msidm_jax.optimize import problem as pm

    p = op.parse_config(tomllib.loads(TWO_DRIVES), "t.toml")
    obj, con, _ = jax.jit(lambda d: pm.design_values(p, d, p.fidelity))(p.baseline)
    single = jax.jit(lambda d: jnp.stack([ob.steady_step(d, i, fidelity=p.fidelity) for i in (4.0, 0.4)]))(p.baseline)
    np.testing.assert_allclose([float(obj[0]), float(con[0])], np.asarray(single), rtol=1e-9)


def test_as_built_keeps_the_wire_that_meets_more(monkeypatch):
    """The verified design is whichever IEC wire around the optimizer's diameter breaks fewer constraints
    and limits, then has the lower verified loss."""
    import tomllib

    from msidm_jax.optimize import run as rn

    p = op.parse_config(tomllib.loads(GEOMETRY), "g.toml")
    d, _ = op.to_design(p, jnp.asarray(op.from_design(p, p.baseline)) + 0.3)
    lo, hi = p.as_built(d)
    scores = {float(lo.winding.wire_diameter): (1, -20.0), float(hi.winding.wire_diameter): (0, -10.0)}
    monkeypatch.setattr(rn, "verified_score", lambda prob, dd, w: scores[float(dd.winding.wire_diameter)])
    assert float(rn.pick_built(p, d, [1.0], log=None).winding.wire_diameter) == float(hi.winding.wire_diameter)
    scores[float(lo.winding.wire_diameter)] = (0, -20.0)
    assert float(rn.pick_built(p, d, [1.0], log=None).winding.wire_diameter) == float(lo.winding.wire_diameter)


def test_elastoplastic_problem_a_starts_from_the_heldout_fit():
    """configs/optimize/a_finest_resolution_elastoplastic.toml copies the held-out validation's
    elasto-plastic fit (docs/heldout/heldout.json) into its baseline: each value to the 6 digits
    written, the bristle damping ratio as sigma1 / (2 sqrt(sigma0 M)) at the fit's 1.33 kg slider."""
    p = op.load_config(os.path.join(ROOT, "configs", "optimize", "a_finest_resolution_elastoplastic.toml"))
    assert p.baseline.friction.model == "elastoplastic"
    fit = json.loads(open(os.path.join(ROOT, "docs", "heldout", "heldout.json")).read())["option_sets"]["elastoplastic"]
    values = {f["name"]: f["value"] for f in fit["fitted"]}
    for name, value in values.items():
        if name in ("coil.resistance", "friction.bristle_damping_ratio"):
            continue  # the winding sets the resistance; the ratio is checked below
        assert float(mj.get_param(p.baseline, name)) == pytest.approx(value, rel=1e-5), name
    sigma1 = float(p.baseline.friction.bristle_damping)
    ratio = sigma1 / (2 * math.sqrt(values["friction.bristle_stiffness"] * 1.33))
    assert ratio == pytest.approx(values["friction.bristle_damping_ratio"], rel=1e-5)


def test_build_sheet_shows_the_return_path_the_problem_varies():
    """The build sheet gives the gap per rod end where a problem varies it (coil.return_path =
    geometry) and the effective permeability where it varies that; a row no design has is left out."""
    import collections

    from msidm_jax.optimize.report import build_sheet

    def entry(par):
        return dict(parameters=par, coil=collections.defaultdict(float), metrics=collections.defaultdict(float),
                    limits=dict(rows=[], active=[], broken=[]))

    geometry = op.load_config(os.path.join(ROOT, "configs", "optimize", "b_target_step_lowest_current_geometry.toml"))
    assert geometry.baseline.coil.return_path == "geometry"
    sheet = "\n".join(build_sheet(geometry, dict(baseline=entry({"housing.gap": 0.387e-3}),
                                                 optimized=[entry({"housing.gap": 31.6e-6})])))
    assert "| air gap per rod end (um; coil.return_path = geometry) | 387 | 32 |" in sheet
    assert "return-path permeability" not in sheet
    effective = op.load_config(os.path.join(ROOT, "configs", "optimize", "b_target_step_lowest_current.toml"))
    par = {"coil.return_permeability": 32.5, "coil.field_area": 157e-6}
    sheet = "\n".join(build_sheet(effective, dict(baseline=entry(par), optimized=[entry(par)])))
    assert "| return-path permeability / flux-path area (mm^2) | 32.5 / 157 | 32.5 / 157 |" in sheet
    assert "air gap" not in sheet
