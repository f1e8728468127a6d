"""jaxdepth: self-supervised monocular depth in JAX."""
