"""The ``msidm`` command line: params listing, simulate outputs, and one-line user errors."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import msidm_jax as mj
from msidm_jax.cli import main, make_parser
from msidm_jax.cli._common import EXIT_CARE, EXIT_CODES, EXIT_FAILED, EXIT_OK, EXIT_USAGE
from pathhelpers import unwritable_folder

COLUMNS = ["time_s", "current_A", "slider_position_m", "slider_velocity_m_s", "counter_mass_position_m",
           "counter_mass_velocity_m_s", "rod_force_N", "friction_force_N"]


def test_params_json_lists_every_parameter(capsys):
    assert main(["params", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == [*mj.PARAMETER_NAMES, *mj.ALIASES]
    design = mj.preset("zhao2018")  # the default preset of msidm params and simulate
    for r in rows:
        assert isinstance(r["unit"], str) and r["unit"]
        assert isinstance(r["range"], str) and r["range"][0] in "[(" and r["range"][-1] in "])"
        assert isinstance(r["source"], str) and r["source"]
        assert r["value"] == float(mj.get_param(design, r["name"]))
        assert r["lo"] <= r["value"] <= r["hi"]


def test_params_table(capsys):
    assert main(["params", "--preset", "printed"]) == 0
    out = capsys.readouterr().out
    lines = out.strip().splitlines()
    assert len(lines) == len(mj.PARAMETER_NAMES) + len(mj.ALIASES)
    for name, line in zip([*mj.PARAMETER_NAMES, *mj.ALIASES], lines):
        assert line.startswith(name + " ")
    assert any(line.startswith("friction.bristle_damping") and " 5 " in line for line in lines)


@pytest.fixture(scope="module")
def simulate_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli")
    csv_path, png_path = out / "f.csv", out / "f.png"
    argv = ["simulate", "--json", "--cycles", "3", "--trajectory", str(csv_path), "--plot", str(png_path)]
    return argv, csv_path, png_path


def test_simulate_writes_json_csv_and_png(simulate_run, capsys):
    argv, csv_path, png_path = simulate_run
    # The default 0-4 A saw-tooth breaks the coil's continuous-duty limits: a result that needs care.
    assert main(argv) == EXIT_CARE
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    assert summary["limits_broken"] == ["coil_current_density", "coil_temperature"]
    assert captured.err.strip() == ("msidm simulate: needs care (exit 5): validity limits broken: "
                                    "coil_current_density, coil_temperature")
    steps = summary["steps_m"]
    assert isinstance(steps, list) and len(steps) == 3 and all(isinstance(s, float) for s in steps)
    assert summary["status"] == "ok" and summary["status_code"] == 0
    assert summary["steady_step_m"] == pytest.approx(np.mean(steps[1:]), rel=1e-12)
    assert summary["steady_step_m"] > 0
    assert summary["mean_velocity_m_s"] == pytest.approx(summary["steady_step_m"] * summary["frequency_Hz"], rel=1e-12)
    # the staircase index (docs/model.md): 10 Hz, 4 A steps are clear and visible to a 120 nm sensor
    assert summary["staircase_index"] > mj.STAIRCASE_CLEAR and summary["staircase_visible"] is True
    assert summary["staircase_departure_m"] == pytest.approx(summary["staircase_index"] * summary["steady_step_m"],
                                                             rel=1e-12)

    with open(csv_path, newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == COLUMNS
    data = np.array(rows[1:], dtype=float)
    samples = 200  # the default --samples-per-cycle
    assert data.shape == (3 * samples + 1, len(COLUMNS))
    t = data[:, 0]
    assert t[0] == 0.0 and t[-1] == pytest.approx(3 / summary["frequency_Hz"], rel=1e-12)
    assert np.all(np.diff(t) > 0)
    assert data[:, 1].min() >= 0.0 and data[:, 1].max() <= summary["current_max_A"] * (1 + 1e-12)
    # the CSV's slider positions at the cycle boundaries give the JSON steps (12 significant digits)
    x = data[:, 2]
    np.testing.assert_allclose(np.diff(x[::samples]), steps, rtol=1e-9, atol=1e-18)
    assert np.all(np.isfinite(data))

    png = png_path.read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 1000


def test_simulate_unwritable_output_is_a_user_error(simulate_run, capsys, tmp_path):
    argv, _, _ = simulate_run
    bad = ["simulate", "--json", "--cycles", "3", "--trajectory", str(tmp_path / "missing" / "f.csv")]
    assert main(bad) == 2
    err = capsys.readouterr().err
    assert err.startswith("msidm: error:") and err.count("\n") == 1 and "Traceback" not in err


ERRORS = [
    (["simulate", "--set", "mechanics.slider_mass=-1"], ["mechanics.slider_mass", "-1", "(0, 1000]"]),
    (["simulate", "--set", "mechanics.counter_mass=0"], ["mechanics.counter_mass", "0", "(0, 1000]"]),
    (["simulate", "--set", "rod.length=0"], ["rod.length", "(0, 10]"]),
    (["simulate", "--set", "rod.area=-1e-6"], ["rod.area", "-1e-06", "(0, 1]"]),
    (["simulate", "--set", "coil.field_area=0"], ["coil.field_area", "(0, 1]"]),
    (["simulate", "--set", "coil.turns=-880"], ["coil.turns", "-880", "(0, 1e+06]"]),
    (["simulate", "--set", "rod.area=2e-4"], ["rod.area", "coil.field_area", "0.0002"]),
    (["simulate", "--set", "friction.mu_static=-0.5"], ["friction.mu_static", "-0.5", "[0, 10]"]),
    (["simulate", "--set", "friction.mu_coulomb=-0.1"], ["friction.mu_coulomb", "[0, 10]"]),
    (["simulate", "--set", "friction.viscous=-1"], ["friction.viscous", "[0, 1e+07]"]),
    (["simulate", "--set", "friction.bristle_damping=-1"], ["friction.bristle_damping"]),
    (["simulate", "--set", "mechanics.rod_damping=-800"], ["mechanics.rod_damping", "-800"]),
    (["simulate", "--set", "mechanics.counter_mass_damping=-1"], ["mechanics.counter_mass_damping"]),
    (["simulate", "--set", "friction.viscous=nan"], ["friction.viscous", "nan"]),
    (["simulate", "--set", "mechanics.slider_mass=inf"], ["mechanics.slider_mass", "inf"]),
    (["simulate", "--set", "rod.length=-inf"], ["rod.length", "-inf"]),
    (["simulate", "--set", "rod.radius=0.008"], ["rod.radius"]),
    (["simulate", "--set", "rod.diameter=2"], ["rod.diameter", "1.12838"]),
    (["simulate", "--set", "nosuch=1"], ["nosuch"]),
    (["simulate", "--set", "rod.length=abc"], ["rod.length", "abc", "not a number"]),
    (["simulate", "--set", "rod.length=0.08m"], ["0.08m"]),
    (["simulate", "--set", "rod.length"], ["NAME=VALUE"]),
    (["simulate", "--set", "=3"], ["NAME=VALUE"]),
    (["simulate", "--current", "4A"], ["4A", "not a number"]),
    (["simulate", "--current", "1e3"], ["drive.current_max", "1000", "[-100, 100]"]),
    (["simulate", "--current", "nan"], ["drive.current_max", "nan"]),
    (["simulate", "--frequency", "-10"], ["--frequency", "-10", "> 0"]),
    (["simulate", "--frequency", "2e5"], ["drive.frequency", "200000", "(0, 100000]"]),
    (["simulate", "--frequency", "ten"], ["ten"]),
    (["simulate", "--set", "drive.rise_fraction=1"], ["drive.rise_fraction", "(0, 1)"]),
    (["simulate", "--cycles", "1"], ["--cycles", ">= 2"]),
    (["simulate", "--cycles", "0"], ["--cycles", "0"]),
    (["simulate", "--cycles", "-3"], ["--cycles", "-3"]),
    (["simulate", "--rtol", "0"], ["--rtol", "0", "> 0"]),
    (["simulate", "--atol=-1e-9"], ["--atol", "-1e-9"]),
    (["simulate", "--rtol", "inf"], ["--rtol", "inf"]),
    (["simulate", "--quiet", "--progress"], ["--quiet", "--progress"]),
    (["sweep", "x.toml", "--chunk", "0"], ["--chunk", "0"]),
    (["sweep", "x.toml", "--devices", "-2"], ["--devices", "-2"]),
    (["sweep", "x.toml", "--num-processes", "0"], ["--num-processes", "0"]),
    (["sweep", "x.toml", "--process-id", "-1"], ["--process-id", "-1"]),
    (["sweep", "x.toml", "--process-id", "1"], ["--process-id", "--num-processes"]),
    (["sweep", "x.toml", "--num-processes", "2"], ["--coordinator"]),
    (["optimize", "x.toml", "--out", "o", "--starts", "0"], ["--starts", "0"]),
    (["optimize", "x.toml", "--out", "o", "--steps", "-1"], ["--steps", "-1"]),
    (["calibrate", "--cycles", "2"], ["--cycles", ">= 3"]),
    (["calibrate", "--starts", "0"], ["--starts", "0"]),
    (["calibrate", "--seed", "-1"], ["--seed", "-1"]),
    (["simulate", "--cycles", "three"], ["three"]),
    (["simulate", "--samples-per-cycle", "0"], ["--samples-per-cycle"]),
    (["simulate", "--preset", "nosuch"], ["nosuch"]),
    (["params", "--preset", "nosuch"], ["nosuch"]),
    (["nosuchcommand"], ["nosuchcommand"]),
    ([], []),
]


@pytest.mark.parametrize("argv,words", ERRORS, ids=[" ".join(a) or "no-args" for a, _ in ERRORS])
def test_user_errors_exit_2_with_one_line(argv, words, capsys):
    assert main(argv) == 2
    captured = capsys.readouterr()
    err = captured.err
    assert err.startswith("msidm: error: "), err
    assert err.count("\n") == 1 and err.endswith("\n"), err
    assert "Traceback" not in err
    for w in words:
        assert w in err, (w, err)
    assert captured.out == ""


def test_installed_console_script():
    """One subprocess run of the installed ``msidm`` script: a user error, then a listing."""
    script = Path(sys.executable).with_name("msidm")
    assert script.exists()
    bad = subprocess.run([str(script), "simulate", "--set", "rod.length=-1"], capture_output=True, text=True,
                         timeout=120)
    assert bad.returncode == 2
    assert bad.stderr.count("\n") == 1 and "rod.length" in bad.stderr and "Traceback" not in bad.stderr
    assert bad.stdout == ""
    good = subprocess.run([str(script), "params", "--json"], capture_output=True, text=True, timeout=120)
    assert good.returncode == 0
    assert [r["name"] for r in json.loads(good.stdout)] == [*mj.PARAMETER_NAMES, *mj.ALIASES]


def _no_simulation(*args, **kwargs):
    raise RuntimeError("simulated before the outputs were checked")


@pytest.mark.parametrize("option", ["--trajectory", "--plot"])
def test_simulate_checks_every_output_before_computing(tmp_path, capsys, monkeypatch, option):
    import msidm_jax._simulate

    monkeypatch.setattr(msidm_jax._simulate, "simulate", _no_simulation)
    targets = {"--trajectory": tmp_path / "ok.csv", "--plot": tmp_path / "ok.png"}
    targets[option] = unwritable_folder(tmp_path) / ("a.csv" if option == "--trajectory" else "a.png")
    argv = ["simulate", "--cycles", "3", "--trajectory", str(targets["--trajectory"]), "--plot", str(targets["--plot"])]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("msidm: error: ") and err.count("\n") == 1 and str(targets[option]) in err, err
    assert not any(p.exists() for p in targets.values())


def test_simulate_friction_model_and_the_friction_work_by_term(capsys):
    """--friction-model sets friction.model; the friction work per cycle is reported by term."""
    assert main(["simulate", "--cycles", "2", "--samples-per-cycle", "200", "--json", "--current", "1.6",
                 "--friction-model", "elastoplastic"]) == EXIT_OK
    out = json.loads(capsys.readouterr().out)
    assert out["friction_model"] == "elastoplastic"
    parts = out["friction_work_parts_J"]
    assert sorted(parts) == ["sigma0_z", "sigma1_dz", "sigma2_v"]
    for k, total in enumerate(out["friction_work_J"]):
        assert total > 0 and total == pytest.approx(sum(p[k] for p in parts.values()), rel=1e-12)


def test_frictionless_pipe_on_the_command_line(capsys):
    """Both friction coefficients 0 is a supported case (a result flagged 'no stick-slip', exit 5);
    one of them 0 is refused in one line."""
    assert main(["simulate", "--cycles", "3", "--json", "--set", "friction.mu_static=0",
                 "--set", "friction.mu_coulomb=0"]) == EXIT_CARE
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    assert out["status_code"] == 4 and all(math.isfinite(s) for s in out["steps_m"])
    assert captured.err.count("\n") == 1 and "needs care" in captured.err and "no stick-slip" in captured.err
    assert main(["simulate", "--cycles", "3", "--set", "friction.mu_coulomb=0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "friction.mu_coulomb = 0" in err and "frictionless" in err


# --- one convention across the commands (issue 15, point 4) ---------------------------------

COMMANDS = ("reproduce", "params", "simulate", "sweep", "optimize", "calibrate", "validate", "sensitivity")
# the least each command needs to parse (nothing runs)
MINIMAL = {"reproduce": [], "params": [], "simulate": [], "sweep": ["x.toml"], "optimize": ["x.toml", "--out", "o"],
           "calibrate": [], "validate": [], "sensitivity": ["--box", "x.toml"]}


def _subparsers():
    import argparse

    (sub,) = [a for a in make_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    return sub.choices


def options_without_help(parser):
    """Every argument of ``parser`` (options and positionals) that has no help text."""
    import argparse

    return [a.option_strings[0] if a.option_strings else a.dest for a in parser._actions
            if not isinstance(a, argparse._HelpAction) and (not a.help or a.help == argparse.SUPPRESS)]


def test_every_option_of_every_command_has_help():
    commands = _subparsers()
    assert sorted(commands) == sorted(COMMANDS)
    assert options_without_help(make_parser()) == []
    missing = {name: options_without_help(p) for name, p in commands.items()}
    assert {k: v for k, v in missing.items() if v} == {}
    # the walk sees a missing help: an option added without one is reported
    p = commands["params"]
    p.add_argument("--undocumented")
    assert options_without_help(p) == ["--undocumented"]


@pytest.mark.parametrize("command", COMMANDS)
def test_the_same_verbosity_options_on_every_command(command, monkeypatch):
    from msidm_jax.cli._common import resolve_verbosity

    def parse(*extra):
        return resolve_verbosity(make_parser().parse_args([command, *MINIMAL[command], *extra]))

    flags = {s for a in _subparsers()[command]._actions for s in a.option_strings}
    assert {"--progress", "--no-progress", "--quiet"} <= flags
    assert (parse("--progress").progress, parse("--progress").quiet) == (True, False)
    assert (parse("--no-progress").progress, parse("--no-progress").quiet) == (False, False)
    assert (parse("--quiet").progress, parse("--quiet").quiet) == (False, True)
    assert parse("--quiet", "--no-progress").progress is False
    # the default: on a terminal without CI, off in CI or when stderr is not a terminal
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    monkeypatch.delenv("CI", raising=False)
    assert parse().progress is True
    monkeypatch.setenv("CI", "1")
    assert parse().progress is False
    monkeypatch.delenv("CI")
    monkeypatch.setattr(sys.stderr, "isatty", lambda: False, raising=False)
    assert parse().progress is False


def test_exit_codes_do_not_collide_with_result_statuses():
    from msidm_jax import STALL_STATUS
    from msidm_jax import STATUS_MESSAGES as STATUS

    assert (EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_CARE) == (0, 1, 2, 5)
    assert len(set(EXIT_CODES)) == len(EXIT_CODES)
    assert EXIT_CARE not in STATUS and EXIT_CARE not in STALL_STATUS


def test_simulate_outcome_for_every_status():
    from msidm_jax import STATUS_MESSAGES as STATUS
    from msidm_jax.cli.simulate import outcome

    codes = {status: outcome(status)[0] for status in STATUS}
    assert codes == {0: EXIT_OK, 1: EXIT_FAILED, 2: EXIT_FAILED, 3: EXIT_CARE, 4: EXIT_CARE}
    assert outcome(0)[1] is None and "not steady" in outcome(3)[1] and "no stick-slip" in outcome(4)[1]
    code, why = outcome(0, ["rod_contact"])
    assert code == EXIT_CARE and why == "validity limits broken: rod_contact"
    code, why = outcome(3, ["coil_temperature"])
    assert code == EXIT_CARE and "not steady" in why and "coil_temperature" in why
    assert outcome(1, ["rod_contact"])[0] == EXIT_FAILED


def test_simulate_quiet_prints_only_the_result_lines(capsys):
    # 1.6 A keeps every validity limit (docs/model.md), so nothing is flagged.
    assert main(["simulate", "--cycles", "2", "--samples-per-cycle", "1", "--quiet", "--current", "1.6"]) == EXIT_OK
    captured = capsys.readouterr()
    lines = captured.out.splitlines()
    assert [line.split()[0] for line in lines] == ["status", "steady", "mean"], lines
    assert captured.err == ""
    assert main(["simulate", "--cycles", "2", "--samples-per-cycle", "1", "--current", "1.6"]) == EXIT_OK
    line = [line for line in capsys.readouterr().out.splitlines() if line.startswith("staircase index")]
    assert len(line) == 1 and "sensor resolution" in line[0], line


def test_sweep_with_failed_lanes_exits_5_and_says_why(tmp_path, capsys):
    """Every lane runs out of its 20-step budget (status 1): the file is written, the run exits 5
    with one line naming the failed variants; so does the up-to-date rerun."""
    cfg = tmp_path / "starved.toml"
    cfg.write_text('[sweep]\nname = "starved"\ncycles = 2\ntransient = 1\n[solver]\nmax_steps_per_cycle = 20\n'
                   '[[variants]]\n"drive.frequency" = 10.0\n[[variants]]\n"drive.frequency" = 20.0\n')
    out = tmp_path / "starved.nc"
    argv = ["sweep", str(cfg), "--out", str(out), "--devices", "1", "--quiet"]
    assert main(argv) == EXIT_CARE
    err = capsys.readouterr().err.splitlines()
    assert out.exists()
    assert err[0].startswith("msidm sweep: 2 variants; 2 failed"), err
    assert len(err) == 2 and "needs care (exit 5)" in err[1] and "2 of 2 variant(s) failed" in err[1], err
    assert main(argv) == EXIT_CARE  # up to date: the file's statuses decide
    err = capsys.readouterr().err.splitlines()
    assert "up to date" in err[0] and "2 of 2 variant(s) failed" in err[-1], err


def test_sweep_outcome():
    from msidm_jax.cli.sweep import outcome

    ok = dict(n_variants=4, failed=0, not_steady=2, no_stick_slip=1, out="s.nc")
    assert outcome(ok) == (EXIT_OK, None)   # not steady / no stick-slip lanes are results of the sweep
    code, why = outcome({**ok, "failed": 1})
    assert code == EXIT_CARE and "1 of 4" in why and "s.nc" in why
    # under a posterior: a failed draw lane needs care too; draws without stick-slip are results
    drawn = {**ok, "draw_lanes": 40, "draws_failed": 0, "draws_no_stick_slip": 7}
    assert outcome(drawn) == (EXIT_OK, None)
    code, why = outcome({**drawn, "draws_failed": 3})
    assert code == EXIT_CARE and "3 of 40 posterior draw lanes failed" in why


def test_sensitivity_outcome():
    """5 where base points were left out of an output's indices, with the count; outputs not computed at
    a case (the stall load at 120 Hz) are not flagged."""
    import types

    import numpy as np

    from msidm_jax.cli.sensitivity import outcome

    res = types.SimpleNamespace(outputs=("step", "stall_load"), cases=("a", "b"), n_base=64,
                                n_used=np.array([[64, 63], [64, 0]]), n_dropped=np.array([[0, 1], [0, 0]]),
                                ST=np.array([[[0.5, 0.5], [0.4, 0.6]], [[0.9, 0.1], [np.nan, np.nan]]]))
    code, why = outcome(res)
    assert code == EXIT_CARE and "step at b: 1 of 64 base points left out" in why and "stall_load" not in why
    res.n_dropped[0, 1], res.n_used[0, 1] = 0, 64
    assert outcome(res) == (EXIT_OK, None)


def test_optimize_outcome():
    from msidm_jax.cli.optimize import outcome

    def point(met):
        terms = {"maximize step at 4 A": 1e-5, **{f"c{j}": 1.0 for j in range(len(met))}}
        return {"terms": terms, "constraints_met": met}

    assert outcome({"optimized": [point([True, True])]}) == (EXIT_OK, None)
    assert outcome({"optimized": [point([])]}) == (EXIT_OK, None)
    code, why = outcome({"optimized": [point([True, False]), point([False, True])]})
    assert code == EXIT_CARE and "c0" in why and "c1" in why and "maximize" not in why
    # an enforced validity limit broken on a verified design needs care too, constraints met or not
    # (robust problem (a)'s optimum met both chance constraints at 1.24x the coil's current density)
    code, why = outcome({"optimized": [{**point([True]), "limits": {"broken": ["coil_current_density"]}}]})
    assert code == EXIT_CARE and "validity limit(s) broken" in why and "coil_current_density" in why
    assert outcome({"optimized": [{**point([True]), "limits": {"broken": []}}]}) == (EXIT_OK, None)


def _report(**change):
    from msidm_jax.reproduce import PAPER

    report = dict(steps_vs_current=dict(step_m=[PAPER["step_min"] + 10e-9, 6e-6, PAPER["step_max"] - 30e-9],
                                        monotonic=True),
                  stick_slip_at_20Hz=True, stick_slip_lost_at_120Hz_20pc=True,
                  frequency_response=dict(max_working_frequency_Hz=118.0),
                  preload_needed_N=50.0, preload_assumed_N=80.0,
                  staircase_4A={"120": dict(index=0.05, departure_m=50e-9, visible=False)})
    report.update(change)
    return report


def test_reproduce_outcome_flags_each_missed_number():
    from msidm_jax.cli.reproduce import outcome
    from msidm_jax.reproduce import PAPER, paper_misses

    assert paper_misses(_report()) == [] and outcome(_report()) == (EXIT_OK, None)
    far = _report(steps_vs_current=dict(step_m=[PAPER["step_min"] + 80e-9, PAPER["step_max"]], monotonic=False))
    misses = paper_misses(far)
    assert len(misses) == 2 and "lowest current" in misses[0] and "80 nm" in misses[0] and "monotonic" in misses[1]
    for change, words in [(dict(stick_slip_at_20Hz=False), "20 Hz"),
                          (dict(stick_slip_lost_at_120Hz_20pc=False), "118 Hz"),
                          (dict(preload_needed_N=90.0), "preload"),
                          (dict(staircase_4A={"120": dict(index=1.4, departure_m=9.7e-6, visible=True)}),
                           "straight line")]:
        code, why = outcome(_report(**change))
        assert code == EXIT_CARE and why.startswith("1 of the paper's results missed") and words in why, why


def test_calibration_log_levels(capsys):
    from msidm_jax.cli.calibrate import calibration_log

    messages = ["msidm calibrate: 3 parameters", "  start 1/2: cost 0.1", "  paper: maximum working frequency 120 Hz",
                "msidm calibrate: wrote preset.toml to out"]
    for progress, quiet, expect in [(True, False, messages), (False, False, [m for m in messages if "start" not in m]),
                                    (False, True, [])]:
        lines = []
        log = calibration_log(progress, quiet, lines)
        for m in messages:
            log(m)
        assert capsys.readouterr().out.splitlines() == expect
        assert lines == (messages if quiet else [])


def test_calibration_outcome_flags_a_best_start_that_did_not_converge():
    from types import SimpleNamespace

    from msidm_jax.cli._common import EXIT_CARE, EXIT_OK
    from msidm_jax.cli.calibrate import calibration_outcome

    def result(*starts):
        return SimpleNamespace(starts=[dict(cost=c, converged=ok, steps=7) for c, ok in starts])

    assert calibration_outcome(result((1e-3, True), (2e-3, False))) == (EXIT_OK, None)
    code, why = calibration_outcome(result((1e-3, False), (2e-3, True)))
    assert code == EXIT_CARE and "did not converge" in why
    code, why = calibration_outcome(result((math.inf, True), (math.inf, False)))
    assert code == EXIT_CARE and "finite" in why


def test_reproduce_marks_each_number_fitted_or_predicted():
    """A number the preset was calibrated to is never reported as a prediction."""
    from msidm_jax.reproduce import basis

    assert basis("zhao2018", True).startswith("fitted") and basis("zhao2018", False) == "predicted"
    assert basis("paper", True) == "predicted"   # the paper preset was fitted to nothing


def test_paper_calibration_starts_from_the_preset_it_is_given(monkeypatch, tmp_path):
    """msidm calibrate (the paper fit): by default the paper preset with the default physics, started from
    the middle of every range; with --preset, that preset's physics and its own values as the first start
    (so --preset zhao2018 re-fits the shipped preset from where it is). The fit itself is stubbed."""
    from types import SimpleNamespace

    from msidm_jax.calibrate import run

    seen = []

    def fake(problem, out_dir, **kw):
        seen.append(problem)
        return SimpleNamespace(starts=[dict(cost=0.1, converged=True, steps=3)]), None, None, None

    monkeypatch.setattr(run, "run_calibration", fake)
    assert main(["calibrate", "--out", str(tmp_path / "a"), "--quiet"]) == 0
    assert main(["calibrate", "--preset", "zhao2018", "--out", str(tmp_path / "b"), "--quiet"]) == 0
    default, given = seen
    assert not default.start_from_base and run.static_options(default.base) == run.DEFAULT_PHYSICS
    assert given.start_from_base and given.base.coil.eddy == "diffusion"
    from msidm_jax.calibrate.problem import current_values

    np.testing.assert_allclose(current_values(given), current_values(given, mj.preset("zhao2018")), rtol=1e-12)
    assert float(given.base.coil.return_permeability) == float(mj.preset("zhao2018").coil.return_permeability)
