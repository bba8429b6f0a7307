"""Every public function and method of iclap_torch has complete type hints (issue 19).

Public: a module whose dotted name has no part starting with "_", a function or
class defined in it (not re-exported) whose name has no leading "_", and of a
public class every method, static/class method and property whose name has no
leading "_", plus ``__init__`` and ``__call__``, defined in its body or in a base
class of the same package (a private base's methods are public on the subclass). Complete: every
parameter (the first one of a method, ``self``/``cls``, excepted; ``*args`` and
``**kwargs`` included) and the return carry an annotation.

    python tests/test_type_hints.py        # lists the offenders and the counts
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import types
from collections.abc import Callable, Iterator

import iclap_torch

_DUNDERS = ("__init__", "__call__")


def _public(name: str) -> bool:
    return not name.startswith("_")


def public_modules(package: types.ModuleType = iclap_torch) -> list[types.ModuleType]:
    """The package and every public module below it, imported."""
    mods = [package]
    for info in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
        if all(_public(part) for part in info.name.split(".")):
            mods.append(importlib.import_module(info.name))
    return mods


def _methods(cls: type) -> Iterator[tuple[str, Callable, bool]]:
    """(name, function, bound) of the public methods defined in the body of ``cls``."""
    for name, obj in vars(cls).items():
        if not (_public(name) or name in _DUNDERS):
            continue
        if isinstance(obj, staticmethod):
            yield name, obj.__func__, False
        elif isinstance(obj, classmethod):
            yield name, obj.__func__, True
        elif isinstance(obj, property):
            if obj.fget is not None:
                yield name, obj.fget, True
        elif inspect.isfunction(obj):
            yield name, obj, True


def public_functions(module: types.ModuleType) -> Iterator[tuple[str, Callable, bool]]:
    """(qualified name, function, bound) of the public functions and methods defined in ``module``."""
    for name, obj in vars(module).items():
        if not _public(name) or getattr(obj, "__module__", None) != module.__name__:
            continue
        if inspect.isfunction(obj):
            yield f"{module.__name__}.{name}", obj, False
        elif inspect.isclass(obj):
            root = module.__name__.split(".")[0]
            for klass in obj.__mro__:  # with the methods a public class inherits from private bases
                if klass.__module__.split(".")[0] == root:
                    for mname, func, bound in _methods(klass):
                        # not the __init__ that typing.Protocol puts on a protocol class
                        if getattr(inspect.unwrap(func), "__module__", "").split(".")[0] == root:
                            yield f"{klass.__module__}.{klass.__name__}.{mname}", func, bound


def missing_annotations(func: Callable, bound: bool) -> list[str]:
    """Names of the parameters of ``func`` without an annotation, and "return" if it has none."""
    func = inspect.unwrap(func)  # a decorated method (e.g. torch.no_grad) is checked as written
    annotations = getattr(func, "__annotations__", {})
    params = list(inspect.signature(func, follow_wrapped=False).parameters.values())
    if bound and params:
        params = params[1:]  # self / cls
    missing = [p.name for p in params if p.name not in annotations]
    if "return" not in annotations:
        missing.append("return")
    return missing


def offenders(modules: list[types.ModuleType]) -> tuple[int, list[str]]:
    """(number of public functions checked, "name: missing, ..." for each incomplete one)."""
    seen: set[int] = set()
    n, bad = 0, []
    for mod in modules:
        for qualname, func, bound in public_functions(mod):
            if id(func) in seen:
                continue
            seen.add(id(func))
            n += 1
            missing = missing_annotations(func, bound)
            if missing:
                bad.append(f"{qualname}: {', '.join(missing)}")
    return n, bad


def test_checker_finds_missing_hints():
    """The checker can fail: it flags a bare parameter, a bare return, *args and **kwargs; not self."""
    mod = types.ModuleType("fake_public")

    def good(x: int, *args: float, **kwargs: str) -> None: ...

    def bare(x, y: int): ...

    def varargs(*args, **kwargs) -> int: ...

    class Thing:
        def __init__(self, a: int) -> None: ...

        def method(self, b) -> int: ...

        @classmethod
        def make(cls) -> Thing: ...

        @staticmethod
        def helper(c): ...

        @property
        def value(self): ...

        def _private(self, z): ...

    for f in (good, bare, varargs, Thing):
        f.__module__ = mod.__name__
        setattr(mod, f.__name__, f)
    for member in vars(Thing).values():  # as if Thing's methods were written in that module
        func = getattr(member, "__func__", None) or getattr(member, "fget", None) or member
        if callable(func) and hasattr(func, "__module__"):
            func.__module__ = mod.__name__
    n, bad = offenders([mod])
    assert n == 8
    assert sorted(bad) == [
        "fake_public.Thing.helper: c, return",
        "fake_public.Thing.method: b",
        "fake_public.Thing.value: return",
        "fake_public.bare: x, return",
        "fake_public.varargs: args, kwargs",
    ]


def test_public_functions_are_annotated():
    n, bad = offenders(public_modules())
    assert n > 500, n  # the walk reached the library (about 590 public functions and methods)
    assert not bad, f"{len(bad)} of {n} public functions lack type hints:\n" + "\n".join(bad)


if __name__ == "__main__":
    total, incomplete = offenders(public_modules())
    print("\n".join(incomplete))
    print(f"{total - len(incomplete)} of {total} public functions and methods fully annotated")
    if incomplete:
        raise SystemExit(1)
