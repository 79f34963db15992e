"""A policy of one's own, named in a scenario as ``[leader.user] object = "module:Class"``: found and checked
when the scenario is loaded, so that a missing module or class, or a class that is not a policy, is a
``file: leader.user.object: reason`` before anything runs (the class is built and run by
:mod:`groundstation.policies.user`).

What is checked here, without building anything: the module imports (from ``leader.user.path`` first, then
``sys.path``), the attribute exists and is a class, its constructor takes the policy context as its one
argument, and it has a callable ``decide``.
"""
from __future__ import annotations

import importlib
import inspect
import sys
from contextlib import contextmanager

from .validate import ScenarioError

KEY = "leader.user.object"


@contextmanager
def _search(path: str | None):
    """``path`` first on ``sys.path`` while a module is imported (the module stays in ``sys.modules``)."""
    if path is None:
        yield
        return
    sys.path.insert(0, path)
    try:
        yield
    finally:
        try:
            sys.path.remove(path)
        except ValueError:  # pragma: no cover - the module took it off itself
            pass


def find_class(spec: str, path: str | None, source: str) -> type:
    """The class ``spec`` (``module:Class``) names, checked to be a policy; :class:`ScenarioError` otherwise."""
    module_name, _, attr = spec.partition(":")
    where = f" (searched {path} first)" if path is not None else ""

    def fail(reason: str):
        return ScenarioError([(source, KEY, reason)])

    try:
        with _search(path):
            module = importlib.import_module(module_name.strip())
    except ModuleNotFoundError as exc:
        if exc.name and module_name.strip().startswith(exc.name):
            raise fail(f"no module named {exc.name!r}{where}") from None
        raise fail(f"module {module_name!r} failed to import: {type(exc).__name__}: {exc}") from None
    except Exception as exc:  # the user's module raised while it was imported
        raise fail(f"module {module_name!r} failed to import: {type(exc).__name__}: {exc}") from None
    obj = module
    for part in attr.strip().split("."):
        if not hasattr(obj, part):
            raise fail(f"module {module_name!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    problems = protocol_problems(obj)
    if problems:
        raise fail(f"{spec} is not a policy: {'; '.join(problems)} (docs/api.md, 'Policies of your own')")
    return obj


def protocol_problems(cls) -> list[str]:
    """Why ``cls`` is not a policy class (empty if it is one): built as ``cls(ctx)``, with ``decide(obs)``."""
    if not inspect.isclass(cls):
        return [f"{cls!r} is not a class"]
    out = []
    if not callable(getattr(cls, "decide", None)):
        out.append("it has no method decide(obs)")
    else:
        try:
            inspect.signature(cls.decide).bind(None, None)
        except TypeError:
            out.append("its decide does not take one argument (the Observation)")
        except ValueError:  # pragma: no cover - a builtin without a signature
            pass
    try:
        inspect.signature(cls).bind(None)
    except TypeError:
        out.append("it is not built as cls(ctx) with the PolicyContext as its one argument")
    except ValueError:  # pragma: no cover
        pass
    return out
