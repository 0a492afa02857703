"""Plot sweeps/prestress_damping.nc: step and speed over prestress stiffness x rod damping."""

from plot_common import plot_maps

if __name__ == "__main__":
    plot_maps("prestress_damping", "mechanics.prestress_stiffness", "mechanics.rod_damping", log=(True, True))
