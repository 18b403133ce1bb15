"""A tiny name -> factory registry, the one way variants (envs, encoders, planners) are chosen."""
from __future__ import annotations

from typing import Callable, Generic, TypeVar

from dinowm_rl.errors import UnknownNameError

T = TypeVar("T")


class Registry(Generic[T]):
    """Maps a config name to an entry; unknown names fail with the list of known ones.

    Examples:
        >>> ENCODERS = Registry("encoder")
        >>> @ENCODERS.register("identity")
        ... def make_identity():
        ...     return lambda x: x
        >>> ENCODERS.get("identity")()(3)
        3
    """

    def __init__(self, kind: str):
        self.kind = kind
        self._entries: dict[str, T] = {}

    def register(self, name: str) -> Callable[[T], T]:
        def decorator(entry: T) -> T:
            old = self._entries.get(name)
            # The same definition imported twice (e.g. by doctest collectors) is not a clash.
            if old is not None and getattr(old, "__qualname__", None) != getattr(entry, "__qualname__", 0):
                raise KeyError(f"{self.kind} {name!r} is registered twice")
            self._entries[name] = entry
            return entry

        return decorator

    def add(self, name: str, entry: T) -> T:
        return self.register(name)(entry)

    def get(self, name: str) -> T:
        try:
            return self._entries[name]
        except KeyError:
            known = ", ".join(sorted(self._entries)) or "(none)"
            raise UnknownNameError(
                f"unknown {self.kind} {name!r}; known {self.kind}s: {known}. "
                f"Set `{self.kind}=<name>` to one of them."
            ) from None

    def names(self) -> list[str]:
        return sorted(self._entries)

    def __contains__(self, name: str) -> bool:
        return name in self._entries
