"""Whether an object or a class meets a ``typing.Protocol``: the members it declares, and what is missing.

The one place in tcp that asks whether something has a member (:mod:`tcp.core.plugins` uses it to check
every stage against its kind's protocol, at registration and when it is built). Every other module uses a
stage's members directly: what a kind's protocol declares, every registered stage has.

This module imports nothing of tcp.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from functools import lru_cache

Lookup = Callable[[str], tuple]
"""``name -> (found, value)``: how a check reads a member of what it checks."""

_PROTOCOL_INTERNALS = frozenset(
    {
        "_is_protocol",
        "_is_runtime_protocol",
        "__init__",
        "__subclasshook__",
        "__protocol_attrs__",
        "__non_callable_proto_members__",
    }
)


@lru_cache(maxsize=64)
def protocol_members(protocol: type) -> dict[str, inspect.Signature | None]:
    """The members a Protocol declares: name -> the method's signature, or None for a data member (an
    annotation). Members of its base protocols included; ``typing.Protocol``'s own machinery left out.
    Cached (a stage is checked each time it is built): do not modify the dict."""
    out: dict[str, inspect.Signature | None] = {}
    for klass in reversed([k for k in protocol.__mro__ if k not in (object,) and k.__module__ != "typing"]):
        for name in inspect.get_annotations(klass):
            out.setdefault(name, None)
        for name, value in klass.__dict__.items():
            if name in _PROTOCOL_INTERNALS or (name.startswith("_") and name != "__call__"):
                continue
            func = value.__func__ if isinstance(value, (classmethod, staticmethod)) else value
            if callable(func):
                out[name] = inspect.signature(func)
    return out


def class_member(cls: type, name: str):
    """``(found, value)`` of ``name`` in the class's own MRO (not its metaclass: every class is callable)."""
    for klass in cls.__mro__:
        if klass is not object and name in klass.__dict__:
            return True, klass.__dict__[name]
    return False, None


def declared_on_class(cls: type, name: str) -> bool:
    return any(name in inspect.get_annotations(klass) for klass in cls.__mro__)


def _signature_problem(name: str, want: inspect.Signature, member, unbound: bool) -> str | None:
    """Why method ``member`` cannot be called as the protocol's ``want`` is (positional arguments, named
    options), or None. ``unbound``: ``member`` was read from a class (its first parameter is self or cls)."""
    func = member.__func__ if isinstance(member, (classmethod, staticmethod)) else member
    try:
        have = inspect.signature(func)
    except (TypeError, ValueError):  # a builtin without a signature: nothing to compare
        return None
    params = list(have.parameters.values())
    if unbound and not isinstance(member, staticmethod) and inspect.isfunction(func) and params:
        params = params[1:]  # self, or cls of a classmethod
    want_params = [p for p in want.parameters.values() if p.name not in ("self", "cls")]
    kinds = {p.kind for p in params}
    var_pos, var_kw = inspect.Parameter.VAR_POSITIONAL in kinds, inspect.Parameter.VAR_KEYWORD in kinds
    positional = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    required = [
        p for p in want_params if p.default is p.empty and p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)
    ]
    if len(positional) < len(required) and not var_pos:
        return f"member '{name}' takes {len(positional)} positional argument(s), the protocol passes {len(required)}"
    named = {p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
    for p in want_params:
        if p.default is not p.empty and p.name not in named and not var_kw:
            return f"member '{name}' does not take the option {p.name}= of the protocol"
    extra = [
        p.name
        for p in params[len(required) :]
        if p.default is p.empty and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
    ]
    if extra:
        return f"member '{name}' requires argument(s) {extra} the protocol does not pass"
    return None


def problems(protocol: type, lookup: Lookup, on_class: bool) -> list[str]:
    """What ``lookup`` (name -> (found, value)) lacks of ``protocol``: one line per missing member or
    mismatched method. ``on_class``: a data member that is not found may be set by ``__init__`` (checked
    on the built stage instead)."""
    out = []
    for name, signature in protocol_members(protocol).items():
        found, value = lookup(name)
        if not found:
            if signature is not None or not on_class:
                out.append(f"missing member '{name}' of the {protocol.__name__} protocol")
            continue
        if signature is None:
            continue
        if isinstance(value, property) or not (callable(value) or isinstance(value, (classmethod, staticmethod))):
            out.append(f"member '{name}' of the {protocol.__name__} protocol is a method, got {type(value).__name__}")
            continue
        problem = _signature_problem(name, signature, value, unbound=on_class)
        if problem:
            out.append(f"{problem} ({protocol.__name__} protocol)")
    return out


def missing_members(obj, protocol: type) -> list[str]:
    """What a built object lacks of ``protocol`` (one line per member; [] when it meets it). For a check of
    an object handed to tcp outside the registry (a kernel passed to a regressor's constructor, a descriptor
    whose state a model keeps)."""
    return problems(protocol, lambda name: object_member(obj, name), on_class=False)


def object_member(obj, name):
    """``(found, value)`` of member ``name`` of an object: its own attribute, or its class's (a method bound,
    a property read)."""
    if name in getattr(obj, "__dict__", {}):
        return True, obj.__dict__[name]
    found, value = class_member(type(obj), name)
    if found and isinstance(value, property):
        return True, getattr(obj, name)
    return (True, getattr(obj, name)) if found else (False, None)
