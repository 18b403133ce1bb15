"""A tiny name -> entry registry, the one way variants (envs, encoders, planners, models) are chosen.

An entry is either registered eagerly (``@REG.register("name")`` on the object itself) or
lazily (``REG.add_lazy("name", "package.module:attr", requires=("pkg",))``): a lazy entry is
imported only when :meth:`Registry.get` asks for it, so :meth:`Registry.names` lists every
entry without importing optional simulators, and a missing optional package is one clear line
naming the pip command.
"""
from __future__ import annotations

import importlib
import importlib.util
from dataclasses import dataclass
from typing import Callable, Generic, TypeVar

from dinowm_rl.errors import MissingDependencyError, UnknownNameError

T = TypeVar("T")


@dataclass(frozen=True)
class LazyEntry:
    """Where a lazily registered entry lives and what it needs."""

    target: str  # "package.module:attribute"
    requires: tuple[str, ...] = ()  # importable module names of optional packages
    pip: str | None = None  # the command that installs them

    def load(self, kind: str, name: str):
        missing = [m for m in self.requires if importlib.util.find_spec(m) is None]
        if missing:
            how = self.pip or f"pip install {' '.join(missing)}"
            raise MissingDependencyError(
                f"{kind} {name!r} needs the optional package(s) {', '.join(missing)}; install with `{how}`."
            )
        module, _, attribute = self.target.partition(":")
        return getattr(importlib.import_module(module), attribute)


class Registry(Generic[T]):
    """Maps a config name to an entry; unknown names fail with the list of known ones.

    Examples:
        >>> ENCODERS = Registry("encoder")
        >>> @ENCODERS.register("identity")
        ... def make_identity():
        ...     return lambda x: x
        >>> ENCODERS.get("identity")()(3)
        3
        >>> ENCODERS.add_lazy("ordered", "collections:OrderedDict")
        >>> ENCODERS.names()
        ['identity', 'ordered']
        >>> ENCODERS.get("ordered").__name__
        'OrderedDict'
    """

    def __init__(self, kind: str):
        self.kind = kind
        self._entries: dict[str, T | LazyEntry] = {}

    def register(self, name: str) -> Callable[[T], T]:
        def decorator(entry: T) -> T:
            old = self._entries.get(name)
            # The same definition imported twice (e.g. by doctest collectors), or the import
            # that a lazy entry points at, is not a clash.
            if old is not None and not isinstance(old, LazyEntry) and (
                getattr(old, "__qualname__", None) != getattr(entry, "__qualname__", 0)
            ):
                raise KeyError(f"{self.kind} {name!r} is registered twice")
            self._entries[name] = entry
            return entry

        return decorator

    def add(self, name: str, entry: T) -> T:
        return self.register(name)(entry)

    def add_lazy(self, name: str, target: str, requires: tuple[str, ...] = (), pip: str | None = None) -> None:
        """Register ``name`` as ``"module:attribute"``, imported on first :meth:`get`."""
        if name in self._entries:
            raise KeyError(f"{self.kind} {name!r} is registered twice")
        self._entries[name] = LazyEntry(target, tuple(requires), pip)

    def get(self, name: str) -> T:
        try:
            entry = self._entries[name]
        except (KeyError, TypeError):
            known = ", ".join(self.names()) or "(none)"
            raise UnknownNameError(
                f"unknown {self.kind} {name!r}; known {self.kind}s: {known}. "
                f"Set `{self.kind}=<name>` to one of them."
            ) from None
        if isinstance(entry, LazyEntry):
            loaded = entry.load(self.kind, name)
            self._entries[name] = loaded
            return loaded
        return entry

    def names(self) -> list[str]:
        return sorted(self._entries)

    def __contains__(self, name: str) -> bool:
        return name in self._entries
