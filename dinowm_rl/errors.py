"""Errors a user can act on: each names the file, key or value at fault and how to fix it."""
import re

_ANSI = re.compile(r"\x1b\[[0-9;]*m")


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


def load_failure_reason(err: BaseException, limit: int = 200) -> str:
    """One line saying why ``torch.load``/safetensors refused a file, without torch's advice.

    ``torch.load(weights_only=True)`` explains at length how to re-run it with
    ``weights_only=False`` (which would execute code from the file); that advice must not reach
    the user, and neither may its line breaks. What remains is the actual reason, e.g.
    ``Unsupported global: GLOBAL __main__.Foo``.
    """
    text = _ANSI.sub("", str(err))
    if "WeightsUnpickler error:" in text:  # keep the reason, drop the how-to-unsafely-load paragraphs
        text = text.split("WeightsUnpickler error:", 1)[1]
        text = re.split(r"\. Please use|\n", text.strip(), maxsplit=1)[0]
        text = f"{text.strip()} (the file holds pickled objects, not only tensors)"
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    text = lines[0] if lines else ""
    text = re.sub(r"[^.;]*weights_only[^.;]*[.;]?", "", text).strip() or "not a plain tensor file"
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return f"{type(err).__name__}: {text}"
