"""Training methods, one module per family, chosen once at set-up by ``--method``.

Importing the package imports every method module, whose ``@register`` fills the registry
behind `get` and `available`; a new method adds its import line here.
"""
from jaxdepth.methods.base import Method, available, get, make_optimizer, register
from jaxdepth.methods import baselines, manydepth, monodepth2, planes, vdn
from jaxdepth.methods.monodepth2 import Monodepth2Method, init_depth_bias

__all__ = ["Method", "Monodepth2Method", "available", "get", "init_depth_bias",
           "make_optimizer", "register",
           # the method modules
           "baselines", "manydepth", "monodepth2", "planes", "vdn"]
