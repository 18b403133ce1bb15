"""Errors a user can act on: each names the file, key or value at fault and how to fix it."""


class DinoWMError(Exception):
    """Base class: the message is meant for the user, printed without a traceback by recipes."""


class ConfigError(DinoWMError, ValueError):
    """A config value has the wrong type or range. The message names the key."""


class UnknownNameError(ConfigError, KeyError):
    """A config names a registry entry (env, encoder, planner, model) that does not exist."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class MissingDependencyError(ConfigError):
    """The chosen entry needs an optional package that is not installed; the message names the pip command."""


class DataError(DinoWMError):
    """A dataset or latent cache on disk is missing, incomplete or corrupt. The message names the path."""


class StaleLatentsError(DataError):
    """A latent cache belongs to another dataset (content or row count differ)."""


class CheckpointError(DinoWMError):
    """A checkpoint or weights file cannot be used. The message names the path."""


class WeightsUnavailableError(DinoWMError):
    """Pre-trained weights cannot be fetched (offline) and no local file was given."""
