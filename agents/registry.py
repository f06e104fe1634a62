"""The one place that maps law names to factories (:class:`formation.agents.api.LawFactory`).

A robot's law is named in its scenario (docs/laws.md):

- a registered name: the built-ins (:mod:`formation.agents.builtin`: ``paper`` for either
  role, ``desai`` and ``gradient`` for followers), registered here by the :func:`register`
  decorator (IR-SIM style, keyed by role and name; a name registered twice for one role raises
  at import, naming it);
- a name an installed distribution declares in the entry-point group ``formation.laws``
  (``[project.entry-points."formation.laws"] mylaw = "mypkg.laws:MyLaw"``), for either role;
- ``"package.module:Name"``: the attribute ``Name`` of an importable module (installed, or its
  folder on ``PYTHONPATH``).

Which name a robot runs (:func:`law_name`): ``[control] law`` when set, for every follower;
else the robot's own ``[[robots]] law`` (default ``"paper"``). :func:`check` is what scenario
loading calls (one-line :class:`LawError`, which the loader turns into exit 2);
:func:`build` is what an agent calls once, before its first tick.

Imports :mod:`formation.agents.api` and the standard library; the built-ins are imported on
first use (they import this module to register themselves).
"""

from __future__ import annotations

import importlib
import importlib.metadata
import inspect
import re
from collections.abc import Callable

from formation.agents.api import LawFactory, Setup

__all__ = [
    "ENTRY_POINTS",
    "LawError",
    "ROLES",
    "build",
    "check",
    "label",
    "law_name",
    "names",
    "register",
    "resolve",
]

ENTRY_POINTS = "formation.laws"  # the entry-point group of installed laws
ROLES = ("follower", "leader")
_REF = re.compile(r"[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*:[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*")
_NAME = re.compile(r"[A-Za-z][\w\-]*")

_REGISTRY: dict[tuple[str, str], LawFactory] = {}  # (role, name) -> factory
_BUILTINS_LOADED = False


class LawError(ValueError):
    """A law name that does not resolve to a law: one line, what is wrong with it."""


def register(name: str, *, role: str = "follower") -> Callable[[LawFactory], LawFactory]:
    """Class (or function) decorator: ``name`` for ``role`` ("follower" or "leader") makes
    this factory. Raises at import when ``(role, name)`` is taken, naming both factories."""
    if role not in ROLES:
        raise ValueError(f"register({name!r}): role {role!r} is not one of {', '.join(ROLES)}")
    if not _NAME.fullmatch(name):
        raise ValueError(f"register({name!r}): a law name is a word of [A-Za-z0-9_-]")

    def deco(factory: LawFactory) -> LawFactory:
        old = _REGISTRY.get((role, name))
        if old is not None and old is not factory:
            raise ValueError(
                f"law {name!r} ({role}) is registered twice: {_qual(old)} and {_qual(factory)}"
            )
        _REGISTRY[(role, name)] = factory
        return factory

    return deco


def _qual(obj: object) -> str:
    return f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', repr(obj))}"


def _load_builtins() -> None:
    global _BUILTINS_LOADED
    if not _BUILTINS_LOADED:
        _BUILTINS_LOADED = True
        importlib.import_module("formation.agents.builtin")


def names(role: str | None = None) -> list[str]:
    """The registered names (of one role, or of either), sorted; entry points not included."""
    _load_builtins()
    return sorted({n for r, n in _REGISTRY if role is None or r == role})


def _entry_point(name: str):
    found = [ep for ep in importlib.metadata.entry_points(group=ENTRY_POINTS) if ep.name == name]
    if not found:
        return None
    values = sorted({ep.value for ep in found})
    if len(values) > 1:
        raise LawError(f"entry point {name!r} of {ENTRY_POINTS} is declared twice: {values}")
    try:
        return found[0].load()
    except Exception as exc:  # noqa: BLE001 - any failure of the user's import is one line
        raise LawError(
            f"entry point {name!r} = {values[0]!r} does not load: {type(exc).__name__}: {exc}"
        ) from None


def _import_ref(ref: str):
    mod_name, _, attr = ref.partition(":")
    try:
        obj = importlib.import_module(mod_name)
    except Exception as exc:  # noqa: BLE001 - the user's module: any failure is one line
        raise LawError(
            f"module {mod_name!r} does not import ({type(exc).__name__}: {exc}); "
            "is it installed or its folder on PYTHONPATH?"
        ) from None
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise LawError(f"module {mod_name!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    return obj


def resolve(name: str, role: str = "follower") -> LawFactory:
    """The factory ``name`` stands for, for a robot of ``role``; raises :class:`LawError`."""
    if role not in ROLES:
        raise LawError(f"role {role!r} is not one of {', '.join(ROLES)}")
    _load_builtins()
    if not isinstance(name, str) or not name:
        raise LawError("expected a law name")
    factory = _REGISTRY.get((role, name))
    if factory is not None:
        return factory
    if ":" in name:
        if not _REF.fullmatch(name):
            raise LawError("expected 'package.module:Name'")
        obj = _import_ref(name)
    else:
        obj = _entry_point(name) if _NAME.fullmatch(name) else None
        if obj is None:
            other = [r for r in ROLES if (r, name) in _REGISTRY]
            if other:
                raise LawError(
                    f"{name!r} is a {other[0]} law, not a {role} law "
                    f"({role} laws: {', '.join(names(role))})"
                )
            raise LawError(
                f"no law {name!r} (registered: {', '.join(names(role))}; or an entry point of "
                f"{ENTRY_POINTS}, or 'package.module:Name')"
            )
    _check_factory(obj)
    return obj


def _check_factory(obj: object) -> None:
    """A factory is a class with a callable ``step``, or a callable taking one argument."""
    if inspect.isclass(obj):
        if not callable(getattr(obj, "step", None)):
            raise LawError(f"{_qual(obj)} is not a law: it has no step(obs) method")
        return
    if not callable(obj):
        raise LawError(f"{_qual(obj)} is not a law: neither a class nor a callable")


def check(name: str, role: str = "follower") -> None:
    """Raise :class:`LawError` unless ``name`` resolves for ``role`` (scenario loading)."""
    resolve(name, role)


def build(name: str, role: str, setup: Setup):
    """The law object for one robot: the factory called with its :class:`Setup`, checked to
    have a ``step``. Exceptions of the factory propagate (the agent reports them)."""
    law = resolve(name, role)(setup)
    if not callable(getattr(law, "step", None)):
        raise LawError(f"{name!r} made {type(law).__name__!r}, which has no step(obs) method")
    return law


def law_name(scenario, robot: str) -> str:
    """The law ``robot`` runs: ``[control] law`` when set, for a follower; else its own."""
    spec = scenario.robot(robot)
    common = getattr(scenario.control, "law", "")
    if spec.role == "follower" and common:
        return common
    return spec.law


def label(name: str) -> str:
    """A word for a law in a status's mode when its command names none: the registered name
    (upper case), or the attribute of ``package.module:Name``, cut to a word of 16."""
    word = name.rpartition(":")[2].rpartition(".")[2] if ":" in name else name.upper()
    word = re.sub(r"[^A-Za-z0-9_\-]", "_", word)[:16]
    return word or "LAW"
