"""ctrljax computes in float64: loading its numerics switches JAX's x64 mode on.

Every ctrljax module that computes imports this one first, and ``ctrljax.<name>`` loads it
before the module holding ``<name>``, so the switch happens before ctrljax creates any array.
It is process-wide (README, "Float64").
"""

import jax

jax.config.update("jax_enable_x64", True)
