import jax

# The library never flips this; the tests and the command line do.
jax.config.update("jax_enable_x64", True)
