"""Coil current waveforms and their kinks (paper section 4: saw-tooth 0-4 A, 10-120 Hz).

Phase phi = frac(f t). Every waveform starts a period at its lowest current (phi = 0). The
times where the current has a kink are returned by ``kink_times`` and declared to the solver
as ``jump_ts`` so that no adaptive step straddles one.
"""

from __future__ import annotations

import jax.numpy as jnp


def _shape(phi, drive):
    """Normalised wave in [0, 1] at phase phi in [0, 1)."""
    if drive.waveform in ("sawtooth", "triangle"):
        r = 0.5 if drive.waveform == "triangle" else drive.rise_fraction
        return jnp.where(phi < r, phi / r, (1.0 - phi) / (1.0 - r))
    if drive.waveform == "sine":
        return 0.5 * (1.0 - jnp.cos(2.0 * jnp.pi * phi))
    # arbitrary: periodic piecewise-linear interpolation of one period of samples.
    s = jnp.asarray(drive.samples)
    n = s.shape[0]
    x = phi * n
    i = jnp.clip(jnp.floor(x).astype(int), 0, n - 1)
    w = x - i
    return (1.0 - w) * s[i] + w * s[(i + 1) % n]


def current(t, drive):
    """Coil current I(t) in A: current_min + (current_max - current_min) * shape(phase)."""
    phi = jnp.mod(t * drive.frequency, 1.0)
    return drive.current_min + (drive.current_max - drive.current_min) * _shape(phi, drive)


def kink_phases(drive):
    """Phases in [0, 1) where the current has a kink."""
    if drive.waveform == "sawtooth":
        return jnp.stack([jnp.zeros_like(drive.rise_fraction), drive.rise_fraction])
    if drive.waveform == "triangle":
        return jnp.array([0.0, 0.5])
    if drive.waveform == "sine":
        return jnp.zeros((0,))
    n = jnp.asarray(drive.samples).shape[0]
    return jnp.arange(n) / n


def kink_times(drive, n_cycles: int):
    """All kink times in [0, n_cycles / f], sorted; a fixed shape for a given waveform and n_cycles."""
    phases = kink_phases(drive)
    cycles = jnp.arange(n_cycles + 1)[:, None]
    return ((cycles + phases[None, :]) / drive.frequency).ravel()
