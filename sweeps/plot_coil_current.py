"""Plot sweeps/coil_current.nc: step and speed over coil turns x peak current, and against N I."""

from plot_common import plot_maps


def by_ampere_turns(ds, ax):
    ni = ds["coil.turns"] * ds["drive.current_max"]
    step = ds.steady_step.where(ds.status == 0) * 1e9
    ax.plot(ni.values.ravel(), step.transpose(*ni.dims).values.ravel(), ".", ms=3)
    ax.set_xlabel("ampere-turns N I_max (A)")
    ax.set_ylabel("steady step (nm)")
    ax.set_title("the step depends on N I only")


if __name__ == "__main__":
    plot_maps("coil_current", "coil.turns", "drive.current_max", extra=by_ampere_turns)
