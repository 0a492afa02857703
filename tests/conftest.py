import jax

# float64 for the physics: steps are nanometres to micrometres on millimetre scales.
jax.config.update("jax_enable_x64", True)
