"""The error a bad setting raises; every CLI reports it as one line (`jaxdepth.cli`)."""


class ConfigError(ValueError):
    """A setting is invalid; the message names the flag (``--name``)."""
