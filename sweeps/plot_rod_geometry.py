"""Plot sweeps/rod_geometry.nc: step and speed over rod length x rod diameter."""

from plot_common import plot_maps

if __name__ == "__main__":
    plot_maps("rod_geometry", "rod.length", "rod.diameter")
