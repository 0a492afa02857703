"""Plot sweeps/mass_ratio.nc: step and speed over slider x counter mass, and step against m / M."""

from plot_common import plot_maps


def by_ratio(ds, ax):
    ratio = ds["mechanics.counter_mass"] / ds["mechanics.slider_mass"]
    step = ds.steady_step.where(ds.status == 0) * 1e9
    for i, m in enumerate(ds["mechanics.slider_mass"].values):
        ax.plot(ratio.isel({"mechanics.slider_mass": i}), step.isel({"mechanics.slider_mass": i}), ".-", lw=0.8,
                label=f"M = {m:.2g} kg" if i % 3 == 0 else None)
    ax.set_xscale("log")
    ax.set_xlabel("mass ratio m / M")
    ax.set_ylabel("steady step (nm)")
    ax.legend(fontsize=7)
    ax.set_title("step against mass ratio")


if __name__ == "__main__":
    plot_maps("mass_ratio", "mechanics.slider_mass", "mechanics.counter_mass", log=(True, True), extra=by_ratio)
