"""Registries by name, so that a scene file can name a submodel by a string.

A class joins a registry by subclassing its base with a ``name``::

    class MyKLaw(KLaw, name="my_law"):
        ...

after which ``KLaw.lookup("my_law")`` returns it and a scene can say
``k_law = "my_law"``. Abstract intermediate classes simply omit ``name``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

from ..errors import SceneError


@dataclass(frozen=True)
class Param:
    """A named, validated parameter of a registered class.

    Parameters
    ----------
    default
        Default value (``None``: required, or derived by the class).
    kind
        Expected Python type: ``float``, ``int``, ``bool`` or ``str``.
    low, high
        Allowed closed range for numbers (``None``: unbounded).
    unit
        Unit, for messages and documentation.
    doc
        The meaning: one paragraph of reStructuredText, the meaning column of
        the scene reference (``python -m fipyseg.scene_reference`` writes its
        tables); a derived default (``None``) is described here.
    open_low, open_high
        Exclude the corresponding end of the range.
    choices
        Allowed values for strings: a tuple, or a function that gives it
        when a value is checked (the names of a registry, which plugins extend).
    """

    default: Any
    kind: type = float
    low: float | None = None
    high: float | None = None
    unit: str = ""
    doc: str = ""
    open_low: bool = False
    open_high: bool = False
    choices: tuple[str, ...] | Callable[[], tuple[str, ...]] | None = None

    def allowed(self) -> tuple[str, ...] | None:
        """The allowed strings now (None: any)."""
        return self.choices() if callable(self.choices) else self.choices

    def describe_range(self) -> str:
        """Human-readable allowed range, e.g. ``"in (0, 1]"``."""
        allowed = self.allowed()
        if allowed is not None:
            return "one of " + ", ".join(repr(c) for c in allowed)
        if self.kind is bool:
            return "true or false"
        if self.low is None and self.high is None:
            return f"a {self.kind.__name__}"
        lo = "-inf" if self.low is None else f"{self.low:g}"
        hi = "inf" if self.high is None else f"{self.high:g}"
        left = "(" if (self.open_low or self.low is None) else "["
        right = ")" if (self.open_high or self.high is None) else "]"
        return f"in {left}{lo}, {hi}{right}"

    def check(self, field: str, value: Any) -> Any:
        """Return ``value`` converted to :attr:`kind`, or raise :class:`SceneError`.

        ``None`` is accepted where the default is ``None`` (a derived value).
        """
        if value is None and self.default is None:
            return None
        if self.kind is bool:
            if not isinstance(value, bool):
                raise SceneError(field, f"must be true or false, got {value!r}")
            return value
        if self.kind is str:
            if not isinstance(value, str):
                raise SceneError(field, f"must be a string, got {value!r}")
            allowed = self.allowed()
            if allowed is not None and value not in allowed:
                raise SceneError(field, f"must be {self.describe_range()}, got {value!r}")
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SceneError(field, f"must be a number {self.describe_range()}, got {value!r}")
        if self.kind is int:
            if not float(value).is_integer():
                raise SceneError(field, f"must be an integer {self.describe_range()}, got {value!r}")
            value = int(value)
        else:
            value = float(value)
        if value != value:  # NaN
            raise SceneError(field, f"must be a number {self.describe_range()}, got nan")
        bad_low = self.low is not None and (value < self.low or (self.open_low and value == self.low))
        bad_high = self.high is not None and (value > self.high or (self.open_high and value == self.high))
        if bad_low or bad_high:
            unit = f" {self.unit}" if self.unit else ""
            raise SceneError(field, f"must be {self.describe_range()}{unit}, got {value:g}")
        return value


class Registered:
    """Mixin giving a class hierarchy a registry of named subclasses.

    The direct subclass of :class:`Registered` is the *base* that owns the
    registry (e.g. ``KLaw``); its named subclasses are the entries.
    ``params`` declares the scene-file parameters of an entry; the entry
    receives them, validated, as keyword arguments.
    """

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    params: ClassVar[dict[str, Param]] = {}
    #: the role of an abstract subclass of the base (e.g. ``"rheology"``): lookups through it see
    #: only its own subclasses, and its messages name the role
    role: ClassVar[str] = ""
    _registry: ClassVar[dict[str, type]]
    _kind: ClassVar[str]

    def __init_subclass__(cls, name: str | None = None, kind: str | None = None, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if Registered in cls.__bases__:
            cls._registry = {}
            cls._kind = kind or cls.__name__
        if name is not None:
            if name in cls._registry and cls._registry[name] is not cls:
                raise ValueError(f"{cls._kind} {name!r} is already registered by {cls._registry[name].__name__}")
            cls.name = name
            cls._registry[name] = cls

    @classmethod
    def registered(cls) -> dict[str, type]:
        """The registered entries that are subclasses of ``cls`` (all of the base's for the base), by name."""
        return {n: c for n, c in cls._registry.items() if issubclass(c, cls)}

    @classmethod
    def kind_name(cls) -> str:
        """What an entry of ``cls`` is called in messages: its role, else the base's kind."""
        return cls.role or cls._kind

    @classmethod
    def lookup(cls, name: str, field: str = "") -> type:
        """The registered subclass of ``cls`` called ``name``; :class:`SceneError` if there is none.

        Through a role's class (e.g. ``Rheology``) only that role's entries are
        found, and the message lists them.
        """
        entries = cls.registered()
        if name in entries:
            return entries[name]
        kind = cls.kind_name()
        allowed = ", ".join(sorted(entries)) or "(none registered)"
        raise SceneError(field or kind, f"unknown {kind} {name!r} (allowed: {allowed})")

    @classmethod
    def all_params(cls) -> dict[str, Param]:
        """Parameters of this class and its bases, most derived last."""
        merged: dict[str, Param] = {}
        for klass in reversed(cls.__mro__):
            merged.update(getattr(klass, "params", {}) if "params" in vars(klass) else {})
        return merged

    @classmethod
    def resolve_params(cls, given: dict[str, Any] | None, field: str) -> dict[str, Any]:
        """Validate ``given`` against :meth:`all_params`, filling in defaults.

        Raises :class:`SceneError` for an unknown key or a bad value.
        """
        given = dict(given or {})
        spec = cls.all_params()
        unknown = sorted(set(given) - set(spec))
        if unknown:
            allowed = ", ".join(sorted(spec)) or "none"
            raise SceneError(
                f"{field}.{unknown[0]}", f"unknown parameter of {cls._kind} {cls.name!r} (allowed: {allowed})"
            )
        out: dict[str, Any] = {}
        for key, par in spec.items():
            if key in given:
                out[key] = par.check(f"{field}.{key}", given[key])
            else:
                out[key] = par.default
        return out

    def set_params(self, given: dict[str, Any]) -> None:
        """Set every declared parameter as an attribute: given values, else defaults."""
        spec = self.all_params()
        unknown = sorted(set(given) - set(spec))
        if unknown:
            raise TypeError(f"{type(self).__name__} got unknown parameter(s) {', '.join(unknown)}")
        for key, par in spec.items():
            setattr(self, key, given.get(key, par.default))

    @classmethod
    def from_params(cls, given: dict[str, Any] | None = None, field: str = "", **context: Any) -> Registered:
        """Build an instance from scene parameters (validated)."""
        return cls(**cls.resolve_params(given, field or cls.name), **context)
