"""Registries of named implementations, looked up one way everywhere.

The package dispatches by name, as colour-science's ``delta_E(..., method=...)`` does: metrics
(:data:`gamut.metric.METRICS`), projection methods (:data:`gamut.project.PROJECTION_METHODS`),
svBRDF mapping methods (:data:`gamut.svbrdf.MAPPING_METHODS`), and in ``halftone`` the
diffusion and resampling methods. A :class:`Registry` is a ``dict`` (iteration, ``in``,
``[name]`` work as before) that also knows what it holds, so that an unknown name and an
unknown parameter give the same one-line messages everywhere. Parameters are checked against
the entry's signature before the call, never by reading the text of a ``TypeError``.

Only the standard library is imported here: ``halftone`` uses this module too, and the
separation-folder format must stay importable without heavy dependencies.

References
----------
.. [Col] colour-science, ``colour.utilities.CanonicalMapping``, ``filter_kwargs`` and
   ``validate_method``: https://colour.readthedocs.io/
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Iterable, Mapping
from typing import Any, TypeVar

__all__ = ["Registry"]

T = TypeVar("T")  # an entry


class Registry(dict):
    """Named implementations of one kind of thing.

    Parameters
    ----------
    kind : str
        What an entry is, for messages: ``"metric"``, ``"projection method"``...
    entries : mapping or iterable of (name, entry) pairs, optional
    error : type of Exception
        Raised for an unknown name or parameter (default ``ValueError``; a subclass of it
        where the caller's errors have their own class).

    Examples
    --------
    >>> def fast(x, scale=1.0):
    ...     return x * scale
    >>> methods = Registry("method", {"fast": fast})
    >>> methods.call("fast", 2.0, scale=3.0)
    6.0
    >>> methods.lookup("slow")
    Traceback (most recent call last):
    ...
    ValueError: unknown method 'slow'; known: fast
    >>> methods.call("fast", 2.0, speed=3.0)
    Traceback (most recent call last):
    ...
    ValueError: method 'fast': unexpected keyword argument 'speed'; accepted: scale
    """

    def __init__(self, kind: str, entries: Mapping[str, T] | Iterable[tuple[str, T]] = (),
                 *, error: type[Exception] = ValueError) -> None:
        super().__init__(entries)
        self.kind = kind
        self.error = error

    def register(self, name: str, entry: T | None = None):
        """Add ``entry`` under ``name``; without ``entry``, a decorator that does."""
        if entry is not None:
            self[name] = entry
            return entry

        def decorate(obj: T) -> T:
            self[name] = obj
            return obj

        return decorate

    def lookup(self, name: Any) -> T:
        """The entry registered as ``name``; :attr:`error` naming the known ones otherwise."""
        try:
            return self[name]
        except (KeyError, TypeError):  # TypeError: an unhashable name such as a list
            raise self.error(f"unknown {self.kind} {name!r}; known: {', '.join(self)}") from None

    def check_params(self, name: str, params: Mapping[str, Any], n_positional: int = 0,
                     target: Callable | None = None) -> None:
        """Raise :attr:`error` if ``target`` (default the entry) does not accept keywords ``params``.

        ``n_positional``: how many leading parameters the caller passes positionally (they are
        not keywords the user may give). An entry with ``**kwargs`` accepts anything.
        """
        target = self.lookup(name) if target is None else target
        try:
            sig = inspect.signature(target)
        except (TypeError, ValueError):  # no introspectable signature: let the call decide
            return
        accepted = []
        for i, p in enumerate(sig.parameters.values()):
            if p.kind is p.VAR_KEYWORD:
                return
            if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and i >= n_positional:
                accepted.append(p.name)
        unexpected = [k for k in params if k not in accepted]
        if unexpected:
            known = ", ".join(accepted) if accepted else "none"
            raise self.error(f"{self.kind} {name!r}: unexpected keyword argument {unexpected[0]!r}; accepted: {known}")

    def call(self, name: str, *args: Any, **params: Any) -> Any:
        """``entry(*args, **params)`` after checking ``name`` and the keywords ``params``."""
        entry = self.lookup(name)
        self.check_params(name, params, n_positional=len(args), target=entry)
        return entry(*args, **params)

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}, [{', '.join(map(repr, self))}])"
