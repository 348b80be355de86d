"""One exception hierarchy for the project; Zenoh and msgpack errors are mapped at the boundary."""


class HfgatError(Exception):
    """Base class of every error this project raises on purpose."""


class ConfigError(HfgatError):
    """A command line, TOML file or config value is invalid. The message names what was
    wrong and what is accepted; the CLI prints it on one line and exits 2."""


class WireError(HfgatError):
    """A message did not decode or validate. Receivers drop it and count it."""


class RunError(HfgatError):
    """A run could not start or had to be aborted (router or world failed)."""
