"""Training methods, one module per family, chosen once at set-up by ``--method``."""
from jaxdepth.methods.base import Method, available, get, init_depth_bias, register

__all__ = ["Method", "available", "get", "init_depth_bias", "register"]
