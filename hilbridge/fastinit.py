"""A cheaper ``__init__`` for the frozen dataclasses made every control cycle.

A frozen dataclass's generated ``__init__`` stores each field with ``object.__setattr__(self,
name, value)`` (its own ``__setattr__`` refuses): a name lookup through the type and a call per
field, about 0.2-0.3 µs each here, 1-2.5 µs an object. The cycle makes several such objects (the
sample, its measurements, the controller's state, the desired state, the commands), so the
master's cycle and the control step pay that several times a cycle. :func:`fast_init` gives the
class an ``__init__`` with the same signature and defaults that stores the fields directly: a
slot's own descriptor, or the instance dictionary. The instances stay frozen (assignment still
raises ``FrozenInstanceError``), ``__post_init__`` still runs, equality, hashing, ``replace`` and
pickling are unchanged (``tests/test_fastinit.py``).
"""

from __future__ import annotations

import dataclasses
from typing import TypeVar

T = TypeVar("T", bound=type)


def fast_init(cls: T) -> T:
    """Give the frozen dataclass ``cls`` the cheaper ``__init__`` (see the module docstring); a
    class this does not cover (not frozen, keyword-only fields, ``default_factory``, ``InitVar``,
    fields left out of ``__init__``) keeps its own, unchanged."""
    params = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen:
        return cls
    fields = dataclasses.fields(cls)
    own_vars = getattr(cls, "__dataclass_fields__", {})
    if any(f._field_type is not dataclasses._FIELD for f in own_vars.values()):  # type: ignore[attr-defined]
        return cls  # an InitVar or ClassVar: the generated __init__ handles them
    if any(not f.init or f.kw_only or f.default_factory is not dataclasses.MISSING for f in fields):
        return cls
    slots = "__slots__" in cls.__dict__
    ns: dict[str, object] = {}
    args, body = [], []
    for f in fields:
        if f.default is not dataclasses.MISSING:
            ns[f"_d_{f.name}"] = f.default
            args.append(f"{f.name}=_d_{f.name}")
        else:
            args.append(f.name)
        if slots:
            ns[f"_s_{f.name}"] = cls.__dict__[f.name].__set__  # the slot's member descriptor
            body.append(f"    _s_{f.name}(self, {f.name})")
        else:
            body.append(f"    d[{f.name!r}] = {f.name}")
    if not slots:
        body.insert(0, "    d = self.__dict__")
    if hasattr(cls, "__post_init__"):
        body.append("    self.__post_init__()")
    source = f"def __init__(self, {', '.join(args)}):\n" + ("\n".join(body) or "    pass") + "\n"
    exec(compile(source, f"<fast_init {cls.__qualname__}>", "exec"), ns)  # noqa: S102 - generated from the fields
    init = ns["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"  # type: ignore[attr-defined]
    init.__doc__ = cls.__dict__["__init__"].__doc__
    setattr(cls, "__init__", init)
    return cls
