"""Sweep engine and sweep runner: physics identity, accuracy bar, chunks, results, config errors."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest
import xarray as xr

import msidm_jax as mj
from msidm_jax import sweep as sw
from msidm_jax.cli import main
from msidm_jax.calibrate.posterior import preset_posterior
from pathhelpers import unwritable_folder

SHIPPED_DRAWS = preset_posterior("zhao2018").n_draws

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow  # ~30 s cold: two tight engine compiles and a reverse-mode simulate; in the full suite (CI)
def test_gradient_through_the_batch_engine():
    """Forward mode through the engine's while loop agrees with central differences and with the
    adaptive simulator's reverse-mode gradient (tight tolerances, so the differences are clean)."""
    d = mj.preset("paper")
    tight = mj.EngineSettings(rtol=1e-9, atol_position=1e-14, atol_velocity=1e-10)

    @jax.jit
    def step(m):
        design = mj.broadcast_design(mj.set_params(d, **{"mechanics.slider_mass": m}), 1)
        return mj.simulate_batch(design, 2, smooth=False, settings=tight).steady_step[0]

    _, g = jax.jit(lambda m: jax.jvp(step, (m,), (1.0,)))(1.33)
    h = 1e-3
    fd = (step(1.33 + h) - step(1.33 - h)) / (2 * h)
    ref = jax.grad(lambda m: mj.simulate(mj.set_params(d, **{"mechanics.slider_mass": m}), 2,
                                         samples_per_cycle=1).steady_step)(1.33)
    assert np.isfinite(g) and float(g) == pytest.approx(float(fd), rel=5e-3)
    assert float(g) == pytest.approx(float(ref), rel=5e-3)


def test_failed_lane_is_flagged_and_others_unaffected():
    """A lane that cannot finish within its step budget is flagged (status 1); the others keep
    their results, identical to a run without it."""
    d = mj.preset("paper")
    good = [mj.set_params(d, **{"drive.current_max": c}) for c in (2.0, 4.0)]
    # Bristles 1000x stiffer: the explicit steps shrink a thousandfold while the lane slides.
    bad = mj.set_params(d, **{"friction.bristle_stiffness": 1e11, "friction.bristle_damping": 7e5})
    settings = mj.EngineSettings(max_steps_per_cycle=3000)
    run = jax.jit(lambda x: mj.simulate_batch(x, 3, settings=settings, smooth=False, lanes=1))
    alone = run(mj.stack_designs(good))
    mixed = run(mj.stack_designs([good[0], bad, good[1]]))
    assert list(np.asarray(alone.status)) == [0, 0]
    assert list(np.asarray(mixed.status)) == [0, 1, 0]
    np.testing.assert_array_equal(np.asarray(mixed.steady_step)[[0, 2]], np.asarray(alone.steady_step))


GRID = """
[sweep]
name = "tiny"
cycles = 3
[grid]
"mechanics.slider_mass" = [0.9, 1.33]
mechanics.counter_mass = { start = 0.2, stop = 0.4, num = 3 }
"""


def test_grid_sweep_dataset_and_no_retrace(tmp_path):
    cfg = sw.parse_config(GRID, str(tmp_path / "tiny.toml"))
    ds, summary = sw.run_sweep(cfg, tmp_path / "tiny.nc", chunk=2, progress=False, log=lambda m: None)
    assert summary["n_chunks"] == 3 and summary["trace_count"] == 1  # one compiled program for all chunks
    assert ds.steady_step.dims == ("mechanics.slider_mass", "mechanics.counter_mass")
    assert ds.steps.dims == ("mechanics.slider_mass", "mechanics.counter_mass", "cycle")
    assert ds.steady_step.attrs["units"] == "m" and ds.mean_velocity.attrs["units"] == "m/s"
    assert ds["mechanics.slider_mass"].attrs["units"] == "kg"
    # the staircase index (docs/model.md): a variable with units, per cycle and per variant
    assert ds.staircase_index.dims == ds.steady_step.dims and ds.staircase.dims == ds.steps.dims
    assert ds.staircase_index.attrs["units"] == "1" and ds.staircase_departure.attrs["units"] == "m"
    assert "straight line" in ds.staircase_index.attrs["long_name"]
    assert ds.staircase_visible.attrs["sensor_resolution_m"] == mj.SENSOR_RESOLUTION
    np.testing.assert_allclose(ds.staircase_departure.values, ds.staircase_index.values * np.abs(ds.steady_step.values),
                               rtol=1e-12)
    assert np.all(ds.staircase_index.values > 0.25) and np.all(np.isnan(ds.staircase.values[..., 0]))
    np.testing.assert_array_equal(ds.staircase_visible.values, ds.staircase_departure.values > mj.SENSOR_RESOLUTION)
    for key in ("jax_version", "diffrax_version", "msidm_jax_version", "precision", "config_toml", "config_hash"):
        assert key in ds.attrs
    assert ds.attrs["precision"] == "float64"
    assert np.all(ds.status.values == 0)
    # One chunk of all six gives the same numbers as three chunks of two.
    ds1, _ = sw.run_sweep(cfg, tmp_path / "one.nc", chunk=6, progress=False, log=lambda m: None)
    np.testing.assert_array_equal(ds1.steady_step.values, ds.steady_step.values)
    # and the engine agrees with the per-design batch call
    on_disk = xr.open_dataset(tmp_path / "tiny.nc")
    xr.testing.assert_identical(on_disk.load(), ds)
    assert not (tmp_path / "tiny.nc.parts").exists()


def test_variants_with_different_frequencies_cycles_and_diameter(tmp_path):
    text = """
[sweep]
cycles = 3
[[variants]]
"drive.frequency" = 10.0
[[variants]]
"drive.frequency" = 50.0
cycles = 5
[[variants]]
"rod.diameter" = 6e-3
"""
    cfg = sw.parse_config(text, str(tmp_path / "v.toml"))
    np.testing.assert_allclose(cfg.design.rod.area[2], np.pi * 36e-6 / 4)
    ds, _ = sw.run_sweep(cfg, tmp_path / "v.nc", progress=False, log=lambda m: None)
    assert ds.steady_step.dims == ("variant",) and ds.sizes["cycle"] == 5
    assert list(ds["cycles"].values) == [3, 5, 3]
    assert np.isnan(ds.steps.values[0, 3:]).all() and np.isfinite(ds.steps.values[1]).all()
    # variant 1 against its own one-variant run: every variant controls its own steps, so its
    # companions change it only through rounding (a batch compiles to other vector code), which
    # the adaptive steps keep at the solver's tolerance
    d = mj.set_params(mj.preset("paper"), **{"drive.frequency": 50.0})
    own = jax.jit(lambda x: mj.simulate_batch(x, 5, smooth=False))(mj.broadcast_design(d, 1))
    np.testing.assert_allclose(ds.steady_step.values[1], float(own.steady_step[0]), rtol=1e-3)
    np.testing.assert_allclose(ds.mean_velocity.values[1], 50.0 * ds.steady_step.values[1])
    np.testing.assert_allclose(ds.staircase_index.values[1], float(own.staircase_index[0]), rtol=1e-3)
    # per-variant coil and mass quantities (closed form, coil_report and mass_budget)
    thin = mj.set_params(mj.preset("paper"), **{"rod.diameter": 6e-3})
    assert ds.coil_copper_mass.dims == ("variant",) and ds.coil_copper_mass.attrs["units"] == "kg"
    np.testing.assert_allclose(ds.coil_copper_mass.values[[0, 2]], [float(mj.copper_mass(mj.preset("paper"))),
                                                                     float(mj.copper_mass(thin))], rtol=1e-12)
    assert ds.coil_copper_mass.values[2] < ds.coil_copper_mass.values[0]  # a thinner rod, shorter turns
    np.testing.assert_allclose(ds.slider_mass_budget.values[2], float(mj.mass_budget(thin).slider), rtol=1e-12)
    # the 0-4 A saw-tooth in each variant's cold wire (not the simulated 3.9 ohm: docs/model.md)
    cold = [float(mj.coil_report(x).cold_resistance) for x in (mj.preset("paper"), mj.preset("paper"), thin)]
    np.testing.assert_allclose(ds.coil_power.values, 4.0**2 / 3 * np.asarray(cold), rtol=1e-12)


def test_sample_lhs_is_stratified_and_reproducible(tmp_path):
    text = """
[sweep]
cycles = 2
[sample]
method = "lhs"
n = 8
seed = 3
[sample.ranges]
"mechanics.slider_mass" = [0.5, 2.0]
"drive.frequency" = { low = 10.0, high = 100.0, scale = "log" }
"""
    a = sw.parse_config(text, "s.toml")
    b = sw.parse_config(text, "s.toml")
    m = a.values["mechanics.slider_mass"]
    np.testing.assert_array_equal(m, b.values["mechanics.slider_mass"])
    assert sorted(np.floor((m - 0.5) / 1.5 * 8).astype(int)) == list(range(8))  # one point per stratum
    assert a.n_variants == 8 and a.design.drive.frequency.shape == (8,)


@pytest.mark.parametrize("text, needles", [
    ("[sweep\ncycles = 3", ["bad.toml", "malformed TOML"]),
    ('[grid]\n"mechanics.slider_mas" = [1.0]', ["bad.toml", "[grid]", "mechanics.slider_mas", "unknown parameter"]),
    ('[grid]\n"mechanics.slider_mass" = [1.0, 5000.0]', ["bad.toml", "mechanics.slider_mass", "5000", "(0, 1000] kg"]),
    ('[[variants]]\n"drive.rise_fraction" = 1.0', ["bad.toml", "drive.rise_fraction", "(0, 1)"]),
    ('[grid]\n"rod.diameter" = [0.02]', ["bad.toml", "rod.area", "coil.field_area"]),
    ('[sample]\nn = 4\n[sample.ranges]\n"coil.turns" = [0.0, 100.0]', ["bad.toml", "coil.turns", "(0, 1e+06]"]),
    ('[sweep]\ncycles = 1\n[grid]\n"coil.turns" = [800.0]', ["bad.toml", "cycles", "transient"]),
    ('[solver]\nc_rise = "x"\n[grid]\n"coil.turns" = [800.0]', ["bad.toml", "c_rise"]),
    ('import os = 1', ["bad.toml", "malformed TOML"]),
    ('[sweep]\nname = 1\n[grid]\n"coil.turns" = [800.0]', ["bad.toml", "'name'", "not a string"]),
    ('[sweep]\ncycels = 3\n[grid]\n"coil.turns" = [800.0]', ["bad.toml", "'cycels'", "did you mean cycles?"]),
    # [posterior] (docs/sweeps.md, "Under a posterior")
    ('[posterior]\nsource = "paper"\n[grid]\n"coil.turns" = [800.0]',
     ["bad.toml", "[posterior] key 'source'", "'paper'", "zhao2018"]),
    ('[posterior]\nsource = "none.json"\n[grid]\n"coil.turns" = [800.0]',
     ["bad.toml", "[posterior] key 'source'", "none.json", "not found"]),
    ('[posterior]\nsource = "zhao2018"\ndraws = 99999\n[grid]\n"coil.turns" = [800.0]',
     ["bad.toml", "[posterior] key 'draws'", "99999", f"[1, {SHIPPED_DRAWS}]"]),
    ('[posterior]\nsource = "zhao2018"\nseed = -1\n[grid]\n"coil.turns" = [800.0]',
     ["bad.toml", "[posterior] key 'seed'", "-1", ">= 0"]),
    ('[posterior]\nsource = "zhao2018"\n[grid]\n"coil.resistance" = [4.0, 5.0]',
     ["bad.toml", "[grid] key 'coil.resistance'", "set by every draw", "zhao2018"]),
    ('[sweep]\npreset = "zhao2018"\n[base]\n"friction.bristle_damping" = 100.0\n[posterior]\nsource = "zhao2018"\n'
     '[grid]\n"coil.turns" = [800.0]', ["bad.toml", "[base] key 'friction.bristle_damping'", "set by every draw"]),
    ('[posterior]\nsourc = "zhao2018"\n[grid]\n"coil.turns" = [800.0]', ["bad.toml", "'sourc'", "did you mean source?"]),
    ('[posterior]\ndraws = 3\n[grid]\n"coil.turns" = [800.0]', ["bad.toml", "[posterior]", "needs source"]),
])
def test_bad_configs_fail_before_computing(tmp_path, capsys, text, needles):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    out = tmp_path / "bad.nc"
    assert main(["sweep", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    for needle in needles:
        assert needle in err, err
    assert "Traceback" not in err and not out.exists() and not (tmp_path / "bad.nc.parts").exists()


POSTERIOR = """
[sweep]
preset = "zhao2018"
cycles = 3
transient = 1

[grid]
"drive.current_max" = [0.4, 4.0]

[posterior]
source = "zhao2018"
draws = 3
seed = 1
"""


def test_posterior_sweep_writes_each_variants_bands_and_resumes(tmp_path):
    """[posterior]: every variant also under 3 draws (2 + 2 x 3 = 8 lanes, two chunks of 4); the
    quantile variables are numpy's over the per-draw ones; killed after one chunk (the file and a
    chunk removed), the sweep recomputes only the missing chunk and writes the same dataset."""
    from msidm_jax.calibrate.posterior import preset_posterior

    cfg = sw.parse_config(POSTERIOR, str(tmp_path / "p.toml"))
    assert cfg.posterior.draws == 3 and "posterior" in cfg.normalized()
    out = tmp_path / "p.nc"
    ds, summary = sw.run_sweep(cfg, out, chunk=4, progress=False, log=lambda m: None, keep_parts=True)
    assert (summary["n_variants"], summary["lanes"], summary["n_chunks"]) == (2, 8, 2)
    assert summary["draw_lanes"] == 6 and summary["draws_failed"] == 0
    dims = ("drive.current_max",)
    assert ds.steady_step.dims == dims and ds.steady_step_draws.dims == dims + ("draw",)
    assert ds.draw_values.dims == ("draw", "posterior_parameter") and ds.sizes["draw"] == 3
    post = preset_posterior("zhao2018").predictive(3, seed=1)  # resampled by the importance weights
    np.testing.assert_array_equal(ds.draw_values.values, post.draws)
    assert list(ds.posterior_parameter.values) == list(post.names)
    for name in ("steady_step", "mean_velocity", "staircase_index", "staircase_departure", "preload_needed"):
        v = ds[f"{name}_draws"].values
        for q, level in (("median", 0.5), ("q05", 0.05), ("q25", 0.25), ("q75", 0.75), ("q95", 0.95)):
            np.testing.assert_array_equal(ds[f"{name}_{q}"].values, np.quantile(v, level, axis=-1))
        assert ds[f"{name}_median"].attrs["units"] == ds[name].attrs["units"]
    assert ds.status_draws.dims == dims + ("draw",) and "flag_meanings" in ds.status_draws.attrs
    for k in ("failed", "not_steady", "no_stick_slip"):
        np.testing.assert_array_equal(ds[f"draws_{k}_fraction"].values,
                                      np.mean(ds.status_draws.values == {"failed": 1, "not_steady": 3,
                                                                         "no_stick_slip": 4}[k], axis=-1)
                                      if k != "failed" else np.mean(np.isin(ds.status_draws.values, (1, 2)), axis=-1))
    # the variants themselves: the preset as calibrated (12.7 um at 4 A), the draws around it
    assert ds.steady_step.values[1] == pytest.approx(12.70e-6, abs=0.1e-6)
    assert np.all(ds.steady_step_draws.values[0] < ds.steady_step_draws.values[1])
    assert ds.attrs["posterior_source"] == "zhao2018" and ds.attrs["posterior_draws"] == 3
    # resume: the file and chunk 1 gone, chunk 0 kept
    out.unlink()
    (tmp_path / "p.nc.parts" / "chunk_000001.npz").unlink()
    ds2, s2 = sw.run_sweep(cfg, out, chunk=4, progress=False, log=lambda m: None)
    assert (s2["chunks_reused"], s2["chunks_computed"]) == (1, 1)
    xr.testing.assert_identical(ds2, ds)
    # other draws are another configuration (the hash covers the draws themselves)
    other = sw.parse_config(POSTERIOR.replace("seed = 1", "seed = 2"), str(tmp_path / "p.toml"))
    assert sw.config_hash(other, {}, 4, "float64") != sw.config_hash(cfg, {}, 4, "float64")
    # an up-to-date file reports its draw lanes too
    _, s3 = sw.run_sweep(cfg, out, chunk=4, progress=False, log=lambda m: None)
    assert s3["up_to_date"] and s3["draw_lanes"] == 6


def test_sweep_draws_needs_a_posterior(tmp_path, capsys):
    path = tmp_path / "g.toml"
    path.write_text(GRID)
    assert main(["sweep", str(path), "--draws", "3"]) == 2
    err = capsys.readouterr().err
    assert "--draws" in err and "--posterior" in err and err.count("\n") == 1


def test_changed_config_never_reuses_stale_chunks(tmp_path):
    logs = []
    cfg = sw.parse_config(GRID, str(tmp_path / "g.toml"))
    sw.run_sweep(cfg, tmp_path / "g.nc", chunk=2, progress=False, log=logs.append, keep_parts=True)
    (tmp_path / "g.nc").unlink()  # as if killed before the final write, chunks left behind
    changed = sw.parse_config(GRID.replace("0.9", "1.0"), str(tmp_path / "g.toml"))
    ds, summary = sw.run_sweep(changed, tmp_path / "g.nc", chunk=2, progress=False, log=logs.append)
    assert summary["chunks_reused"] == 0 and summary["chunks_computed"] == 3
    assert any("discarding 3 chunk(s)" in m and "configuration changed" in m for m in logs)
    assert ds["mechanics.slider_mass"].values[0] == 1.0


def _sweep_cmd(cfg, out, *extra):
    return [sys.executable, "-m", "msidm_jax.cli", "sweep", str(cfg), "--out", str(out), "--devices", "1", *extra]


# The CLI in a subprocess whose chunk store sleeps a second after saving each chunk: a test-only hook
# (the production code has none) that widens the window in which the test kills the run, with Ctrl-C's
# default handler (below).
SLOW_CHUNKS = """
import signal, sys, time
# Ctrl-C as in a terminal, whatever this process inherited: a child of a process that ignores SIGINT
# (as a pytest-xdist worker may) starts with SIGINT ignored, and Python then installs no handler
signal.signal(signal.SIGINT, signal.default_int_handler)
from msidm_jax.sweep import store
_save = store.ChunkStore.save
def save(self, i, result):
    _save(self, i, result)
    time.sleep(1.0)
store.ChunkStore.save = save
from msidm_jax.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _slow_sweep_cmd(cfg, out, *extra):
    return [sys.executable, "-c", SLOW_CHUNKS, *_sweep_cmd(cfg, out, *extra)[3:]]


@pytest.mark.slow  # three sweep subprocesses per signal, each importing JAX and compiling
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT])
def test_killed_sweep_resumes_to_an_identical_file(tmp_path, sig):
    cfg = tmp_path / "k.toml"
    cfg.write_text(GRID)
    out = tmp_path / "k.nc"
    env = dict(os.environ, CI="1")
    proc = subprocess.Popen(_slow_sweep_cmd(cfg, out, "--chunk", "1"), env=env, cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    parts = tmp_path / "k.nc.parts"
    t0 = time.monotonic()
    while len(list(parts.glob("chunk_*.npz"))) < 2:
        assert proc.poll() is None and time.monotonic() - t0 < 60, proc.communicate()
        time.sleep(0.05)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == (-9 if sig == signal.SIGKILL else 130), err
    assert not out.exists()
    done = len(list(parts.glob("chunk_*.npz")))
    assert 2 <= done < 6
    res = subprocess.run(_sweep_cmd(cfg, out, "--chunk", "1"), env=dict(os.environ, CI="1"), cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert f"computed {6 - done}, reused {done}" in res.stderr
    ref = tmp_path / "ref.nc"
    ref_cfg = sw.parse_config(GRID, str(cfg))
    sw.run_sweep(ref_cfg, ref, chunk=1, progress=False, log=lambda m: None)
    assert out.read_bytes() == ref.read_bytes()


def test_progress_bar_on_request_and_quiet_in_ci(tmp_path, capsys, monkeypatch):
    cfg = sw.parse_config(GRID, str(tmp_path / "p.toml"))
    monkeypatch.setenv("CI", "1")
    sw.run_sweep(cfg, tmp_path / "quiet.nc", chunk=3, log=lambda m: None)  # progress=None: automatic
    assert "variant" not in capsys.readouterr().err
    sw.run_sweep(cfg, tmp_path / "bar.nc", chunk=3, progress=True, log=lambda m: None)
    err = capsys.readouterr().err
    assert "6/6" in err and "variant" in err


def _no_plan(*args, **kwargs):
    raise RuntimeError("planned the sweep before its output was checked")


@pytest.mark.parametrize("case", ["unwritable folder", "output is a folder"])
def test_sweep_checks_its_output_before_computing(tmp_path, capsys, monkeypatch, case):
    from msidm_jax.sweep import run as sweep_run

    monkeypatch.setattr(sweep_run, "make_plan", _no_plan)
    cfg = tmp_path / "g.toml"
    cfg.write_text(GRID)
    if case == "unwritable folder":
        out = unwritable_folder(tmp_path) / "g.nc"
    else:
        out = tmp_path / "g.nc"
        out.mkdir()
    assert main(["sweep", str(cfg), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("msidm: error: ") and err.count("\n") == 1 and str(out) in err, err


def test_every_static_option_is_a_base_option_of_a_sweep():
    """A sweep's [base] takes each string-valued option of the parameters (one list, _params.STATIC_OPTIONS),
    the return path and the friction law among them, and refuses a value outside its choices."""
    from msidm_jax._params import STATIC_OPTIONS
    from msidm_jax.sweep.config import parse_config

    assert {"coil.return_path", "friction.model"} <= set(STATIC_OPTIONS)
    for name, choices in STATIC_OPTIONS.items():
        choice = [c for c in choices if c != "arbitrary"][-1]  # an arbitrary waveform also needs its samples
        # coil.eddy = 'diffusion' needs an amplifier (the default source is ideal)
        extra = '"amplifier.mode" = "current"\n' if (name, choice) == ("coil.eddy", "diffusion") else ""
        cfg = parse_config(f'[sweep]\nname = "s"\ncycles = 2\n[base]\n"{name}" = "{choice}"\n{extra}'
                           '[[variants]]\n"drive.frequency" = 10.0\n')
        assert mj.get_param(cfg.design, name) == choice, name
    with pytest.raises(mj.ConfigError, match="coil.return_path"):
        parse_config('[sweep]\nname = "s"\ncycles = 2\n[base]\n"coil.return_path" = "copper"\n'
                     '[[variants]]\n"drive.frequency" = 10.0\n')
