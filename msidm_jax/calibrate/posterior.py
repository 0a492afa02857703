"""The calibration's posterior: a Laplace approximation at the optimum, its draws, and their file.

In the log of the fitted values, theta = log(values), the posterior is approximated by a normal
centred at the fit's optimum theta_hat with precision

    H = J^T J + diag(1 / s0^2),

J the Jacobian of the data residuals (already divided by each target's sigma) with respect to
theta at the optimum (``identifiability``'s), and the prior on each theta_j a normal centred on
the log-midpoint of its documented range with s0 = (log hi - log lo) / 4, i.e. the range is the
prior's +-2 sigma (docs/calibration.md, "Posterior"). Draws outside a range are redrawn (the
prior is truncated to the box the fit searches). Directions the data do not see keep the
prior's width; the ones they pin shrink to the data's sigma.

``Posterior`` holds the draws as parameter values with their names; ``save`` / ``load`` write and
read a JSON file (``msidm calibrate`` writes ``posterior.json`` beside ``preset.toml``) and
``posterior_designs`` sets a design's fitted values to each draw (a batch of designs for the
batch engine, one lane per draw).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

__all__ = ["Posterior", "laplace", "save", "load", "preset_posterior", "posterior_designs", "FORMAT"]

FORMAT = "msidm-posterior/1"


@dataclasses.dataclass(frozen=True)
class Posterior:
    """Draws of the fitted values given the data and the priors."""

    names: tuple            # dotted parameter names (calibrate.problem.PARAMETERS)
    lo: np.ndarray          # (n,) each range's lower end
    hi: np.ndarray          # (n,) upper end
    optimum: np.ndarray     # (n,) the fit's values
    mean_log: np.ndarray    # (n,) the normal's centre in log(values)
    cov_log: np.ndarray     # (n, n) its covariance in log(values)
    draws: np.ndarray       # (S, n) values, inside [lo, hi]
    method: str = "laplace"
    source: str = ""        # what was fitted to what
    diagnostics: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        n = len(self.names)
        if self.draws.ndim != 2 or self.draws.shape[1] != n:
            raise ValueError(f"posterior draws have shape {self.draws.shape}, expected (S, {n}) for {n} names")
        if self.draws.shape[0] < 1:
            raise ValueError("a posterior needs at least one draw")

    @property
    def n_draws(self) -> int:
        return int(self.draws.shape[0])

    def sd_log(self):
        """Each log-value's posterior standard deviation."""
        return np.sqrt(np.diag(self.cov_log))

    def interval(self, level: float = 0.9):
        """(lo, hi) of each value's central ``level`` interval over the draws."""
        q = (1 - level) / 2
        return np.quantile(self.draws, q, axis=0), np.quantile(self.draws, 1 - q, axis=0)

    def subset(self, n: int, seed: int = 0) -> "Posterior":
        """``n`` of the draws (the first n if n >= S: all), chosen without replacement (seeded)."""
        if n >= self.n_draws:
            return self
        idx = np.sort(np.random.default_rng(seed).choice(self.n_draws, n, replace=False))
        return dataclasses.replace(self, draws=self.draws[idx])


def prior_log(lo, hi):
    """(mean, sd) of the prior on log(values): the log-midpoint, a quarter of the log-range."""
    a, b = np.log(np.asarray(lo, float)), np.log(np.asarray(hi, float))
    return (a + b) / 2, (b - a) / 4


def laplace(result, ident=None, *, n_draws: int = 1000, seed: int = 0) -> Posterior:
    """The Laplace approximation at a ``FitResult``'s optimum (``ident``: its ``identifiability``
    report, computed when not given) and ``n_draws`` draws of it, truncated to the ranges."""
    if n_draws < 1:
        raise ValueError(f"n_draws = {n_draws}: at least 1 draw")
    if ident is None:
        from .fit import identifiability

        ident = identifiability(result, n_profile=2)
    problem = result.problem
    lo = np.array([p.lo for p in problem.parameters])
    hi = np.array([p.hi for p in problem.parameters])
    jac = np.asarray(ident["jacobian"], float)
    if not np.all(np.isfinite(jac)):
        raise ValueError("the residuals' Jacobian at the optimum is not finite: no Laplace approximation")
    _, s0 = prior_log(lo, hi)
    precision = jac.T @ jac + np.diag(1 / s0 ** 2)
    cov = np.linalg.inv(precision)
    cov = (cov + cov.T) / 2
    mean = np.log(np.asarray(result.values, float))
    draws, redrawn = _truncated_normal(mean, cov, np.log(lo), np.log(hi), n_draws, seed)
    diag = dict(seed=int(seed), redrawn_fraction=float(redrawn),
                data_singular_values=[float(v) for v in np.asarray(ident["singular_values"])],
                data_cost=float(result.data_cost))
    return Posterior(names=tuple(problem.names), lo=lo, hi=hi, optimum=np.asarray(result.values, float),
                     mean_log=mean, cov_log=cov, draws=np.exp(draws), method="laplace",
                     source=str(problem.targets.name or "data"), diagnostics=diag)


def _truncated_normal(mean, cov, a, b, n, seed):
    """n draws of N(mean, cov) inside the box [a, b] by redrawing those outside; returns (draws,
    fraction of draws that had to be redrawn)."""
    rng = np.random.default_rng(seed)
    chol = np.linalg.cholesky(cov)
    out, tried, kept = [], 0, 0
    while kept < n:
        z = mean + rng.standard_normal((max(n, 64), mean.size)) @ chol.T
        inside = z[np.all((z >= a) & (z <= b), axis=1)]
        tried, kept = tried + len(z), kept + len(inside)
        out.append(inside)
        if tried > 1000 * n:
            raise RuntimeError("the posterior's mass lies outside the parameter ranges: cannot draw inside them")
    return np.concatenate(out)[:n], 1 - kept / tried


def _array(x):
    return np.asarray(x, float).tolist()


def save(path, post: Posterior):
    """Write ``post`` as JSON (``FORMAT``), atomically."""
    from .._validation import atomic_write

    doc = dict(format=FORMAT, method=post.method, source=post.source, names=list(post.names),
               lo=_array(post.lo), hi=_array(post.hi), optimum=_array(post.optimum),
               mean_log=_array(post.mean_log), cov_log=_array(post.cov_log), draws=_array(post.draws),
               diagnostics=post.diagnostics)
    atomic_write(Path(path), lambda tmp: tmp.write_text(json.dumps(doc)))


def load(path) -> Posterior:
    """Read a posterior file written by ``save`` (``msidm calibrate``'s posterior.json); errors
    name the file and what is wrong with it."""
    from .problem import PARAMETERS

    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"posterior file {path} not found (msidm calibrate writes posterior.json)") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"posterior file {path} is not JSON: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ValueError(f"posterior file {path}: format {doc.get('format') if isinstance(doc, dict) else None!r}, "
                         f"expected {FORMAT!r}")
    unknown = [n for n in doc["names"] if n not in PARAMETERS]
    if unknown:
        raise ValueError(f"posterior file {path}: unknown parameter {unknown[0]!r}; known: {', '.join(PARAMETERS)}")
    draws = np.asarray(doc["draws"], float)
    if not np.all(np.isfinite(draws)) or np.any(draws <= 0):
        raise ValueError(f"posterior file {path}: draws must be finite and positive")
    return Posterior(names=tuple(doc["names"]), lo=np.asarray(doc["lo"], float), hi=np.asarray(doc["hi"], float),
                     optimum=np.asarray(doc["optimum"], float), mean_log=np.asarray(doc["mean_log"], float),
                     cov_log=np.asarray(doc["cov_log"], float), draws=draws, method=str(doc.get("method", "")),
                     source=str(doc.get("source", "")), diagnostics=dict(doc.get("diagnostics", {})))


def paper_preset_laplace(name: str = "zhao2018", n_draws: int = 1000, seed: int = 0) -> Posterior:
    """The Laplace approximation of the paper calibration at a calibrated preset's values (no fit):
    what presets/zhao2018.posterior.json holds (``python -m msidm_jax.calibrate.posterior`` writes it)."""
    from .._params import preset, set_params
    from .fit import result_at
    from .problem import current_values
    from .run import paper_problem

    problem = paper_problem(set_params(preset("paper"), **{"amplifier.mode": preset(name).amplifier.mode}))
    result = result_at(problem, current_values(problem, preset(name)))
    post = laplace(result, n_draws=n_draws, seed=seed)
    return dataclasses.replace(post, source=f"paper calibration at preset {name}")


def preset_posterior(name: str) -> Posterior:
    """The posterior shipped with a calibrated preset (``zhao2018``: presets/zhao2018.posterior.json,
    the Laplace approximation at the preset's values, written by ``msidm calibrate``'s code)."""
    path = Path(__file__).resolve().parent.parent / "presets" / f"{name}.posterior.json"
    if not path.exists():
        shipped = sorted(p.name.split(".")[0] for p in path.parent.glob("*.posterior.json"))
        raise ValueError(f"preset {name!r} has no shipped posterior; presets with one: {', '.join(shipped) or 'none'}")
    return load(path)


def posterior_designs(design, post: Posterior, n: int | None = None, seed: int = 0):
    """``design`` with its fitted values set to each draw: a batch of designs (leaves of shape
    (S,), or (n,) for ``n`` of the draws), lane k the k-th draw; everything not fitted stays the
    design's (so a design variant's geometry, drive and load carry over to every draw)."""
    import jax.numpy as jnp

    from .._engine import broadcast_design
    from .problem import with_fitted

    post = post if n is None else post.subset(n, seed)
    d = broadcast_design(design, post.n_draws)
    return with_fitted(d, post.names, [jnp.asarray(post.draws[:, j]) for j in range(len(post.names))])


if __name__ == "__main__":  # regenerate the shipped posterior of zhao2018
    from .._validation import enable_x64

    enable_x64()
    out = Path(__file__).resolve().parent.parent / "presets" / "zhao2018.posterior.json"
    save(out, paper_preset_laplace("zhao2018"))
    print(f"wrote {out}")
