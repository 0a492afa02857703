"""Plot sweeps/current_frequency.nc: step-size and speed maps over peak current x frequency."""

from plot_common import plot_maps


def speed_lines(ds, ax):
    speed = ds.mean_velocity.where(ds.status == 0) * 1e6
    for i, c in enumerate(ds["drive.current_max"].values):
        if i % 3 == 0:
            ax.plot(ds["drive.frequency"], speed.isel({"drive.current_max": i}), ".-", label=f"{c:.2g} A")
    ax.set_xlabel("drive.frequency (Hz)")
    ax.set_ylabel("mean velocity (µm/s)")
    ax.legend(fontsize=7)
    ax.set_title("speed against frequency")


if __name__ == "__main__":
    plot_maps("current_frequency", "drive.frequency", "drive.current_max", extra=speed_lines)
