"""No module of vgt_sym keeps mutable state (issue 8: no module-level caches or globals).

Per-call state lives in a :class:`vgt_sym.Data` (one per thread), constants in the read-only
``Model``. Two checks over every module of ``src/vgt_sym``:

* the source (ast): no ``global`` statement anywhere, and no module-level assignment whose value
  builds a mutable container (a dict, list or set display or comprehension, or a call of
  ``dict``/``list``/``set``/``WeakKeyDictionary``/``threading.local``/``Lock``/...) other than
  as the direct argument of an immutable wrapper (``MappingProxyType``, ``frozenset``,
  ``tuple``);
* the imported module: every name its module level assigns holds an immutable value -- a
  number, string, bytes, path, None, a tuple/frozenset/MappingProxyType of immutable values, a
  read-only NumPy array, a compiled regular expression, a frozen dataclass or a named tuple of
  immutable values, a SymPy expression, or a function, class, module or type alias.
"""

from __future__ import annotations

import ast
import dataclasses
import enum
import importlib
import re
import types
import typing
from pathlib import Path, PurePath

import numpy as np
import pytest

import vgt_sym
import vgt_sym.validate
from tests.test_package_structure import _modules  # the one walk over vgt_sym's modules

PKG = Path(vgt_sym.__file__).resolve().parent

MUTABLE_CALLS = frozenset({
    "dict", "list", "set", "bytearray", "defaultdict", "OrderedDict", "Counter", "deque",
    "WeakKeyDictionary", "WeakValueDictionary", "WeakSet", "local", "Lock", "RLock",
    "Semaphore", "BoundedSemaphore", "Event", "Condition", "ChainMap", "SimpleNamespace",
})
IMMUTABLE_WRAPPERS = frozenset({"MappingProxyType", "frozenset", "tuple"})
MUTABLE_NODES = (ast.Dict, ast.List, ast.Set, ast.DictComp, ast.ListComp, ast.SetComp)


MODULES = _modules()


def _call_name(node: ast.Call) -> str:
    f = node.func
    return f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""


def _module_level(tree: ast.Module):
    """The assignments executed at module level (also inside module-level if/try/with)."""
    stack = list(tree.body)
    while stack:
        node = stack.pop(0)
        if isinstance(node, (ast.Assign, ast.AnnAssign, ast.AugAssign)):
            yield node
        elif isinstance(node, (ast.If, ast.Try, ast.With)):
            for field in ("body", "orelse", "finalbody", "handlers"):
                for child in getattr(node, field, []):
                    stack.extend(child.body if isinstance(child, ast.ExceptHandler) else [child])


def _mutable_makers(node: ast.AST, wrapped: bool = False):
    """The nodes of a module-level value that build a mutable container which the module then
    keeps: displays and comprehensions (unless the direct argument of an immutable wrapper) and
    calls of mutable constructors, found through tuples, wrappers, operators and conditionals.
    (The arguments of other calls are consumed by the call; what it returns is checked on the
    imported module.)"""
    if isinstance(node, MUTABLE_NODES):
        if not wrapped:
            yield node
        if isinstance(node, ast.Dict):
            for child in (*[k for k in node.keys if k is not None], *node.values):
                yield from _mutable_makers(child)
        elif isinstance(node, (ast.List, ast.Set)):
            for child in node.elts:
                yield from _mutable_makers(child)
    elif isinstance(node, ast.Tuple):
        for child in node.elts:
            yield from _mutable_makers(child)
    elif isinstance(node, ast.Starred):
        yield from _mutable_makers(node.value)
    elif isinstance(node, ast.BinOp):
        yield from _mutable_makers(node.left)
        yield from _mutable_makers(node.right)
    elif isinstance(node, ast.IfExp):
        yield from _mutable_makers(node.body)
        yield from _mutable_makers(node.orelse)
    elif isinstance(node, ast.Call):
        name = _call_name(node)
        if name in MUTABLE_CALLS:
            yield node
        elif name in IMMUTABLE_WRAPPERS:
            for arg in node.args:
                yield from _mutable_makers(arg, wrapped=True)


def _targets(node) -> list[str]:
    targets = node.targets if isinstance(node, ast.Assign) else [node.target]
    names = []
    for t in targets:
        for n in ast.walk(t):
            if isinstance(n, ast.Name):
                names.append(n.id)
    return names


@pytest.mark.parametrize("name", sorted(MODULES))
def test_source_has_no_global_statement_or_mutable_module_value(name):
    path = MODULES[name]
    tree = ast.parse(path.read_text(), str(path))
    faults = [f"{path.name}:{n.lineno}: `global {', '.join(n.names)}`"
              for n in ast.walk(tree) if isinstance(n, ast.Global)]
    for node in _module_level(tree):
        if isinstance(node, ast.AugAssign):
            faults.append(f"{path.name}:{node.lineno}: augmented assignment at module level")
            continue
        if node.value is None:
            continue
        for maker in _mutable_makers(node.value):
            faults.append(f"{path.name}:{node.lineno}: {', '.join(_targets(node))} = "
                          f"{ast.unparse(maker)[:60]} (mutable; use a tuple, frozenset or "
                          f"MappingProxyType)")
    assert not faults, "module-level mutable state:\n" + "\n".join(faults)


def _immutable(value, depth: int = 0) -> bool:
    if depth > 20:
        return False
    if value is None or isinstance(value, (bool, int, float, complex, str, bytes, range,
                                           enum.Enum, re.Pattern, np.dtype, np.generic,
                                           PurePath)):
        return True
    if isinstance(value, (types.FunctionType, types.BuiltinFunctionType, types.ModuleType,
                          type, types.MethodType, property)):
        return True
    if isinstance(value, (typing.TypeVar, types.GenericAlias, types.UnionType)) \
            or type(value).__module__ == "typing":
        return True  # type aliases (Literal[...], Callable[...], NDArray[...])
    if type(value).__module__.startswith("sympy.") and hasattr(value, "func"):
        return True  # SymPy expressions are immutable by design (sp.pi, sp.E)
    if isinstance(value, np.ndarray):
        return not value.flags.writeable
    if isinstance(value, (tuple, frozenset)):  # named tuples included
        return all(_immutable(v, depth + 1) for v in value)
    if isinstance(value, types.MappingProxyType):
        return all(_immutable(k, depth + 1) and _immutable(v, depth + 1)
                   for k, v in value.items())
    if dataclasses.is_dataclass(value) and value.__dataclass_params__.frozen:
        return all(_immutable(getattr(value, f.name), depth + 1)
                   for f in dataclasses.fields(value))
    return False


# (cli.__main__ runs the CLI when imported; its source is checked above)
@pytest.mark.parametrize("name", sorted(n for n in MODULES if not n.endswith("__main__")))
def test_module_level_values_are_immutable(name):
    module = importlib.import_module(name)
    tree = ast.parse(MODULES[name].read_text())
    faults = []
    for node in _module_level(tree):
        for target in _targets(node):
            value = getattr(module, target, None)
            if target != "__all__" and not _immutable(value):
                faults.append(f"{name}.{target}: {type(value).__name__} {str(value)[:60]}")
            elif target == "__all__" and not isinstance(value, tuple):
                faults.append(f"{name}.__all__ is a {type(value).__name__}, not a tuple")
    assert not faults, "module-level mutable values:\n" + "\n".join(faults)


def test_the_scan_catches_what_it_must():
    """The source check flags each kind of mutable module value, and accepts the constants."""
    bad = ["X = {}", "X = []", "X = {1}", "X = dict()", "X = weakref.WeakKeyDictionary()",
           "X = threading.local()", "X = threading.Lock()", "X = {k: 1 for k in 'ab'}",
           "X = MappingProxyType({'a': {'b': 1}})", "X = (1, [])", "X: dict = {}",
           "X = [0] * 3", "X = (1, 2) if A else []"]
    good = ["X = MappingProxyType({'a': (1, 2)})", "X = frozenset({1, 2})", "X = (1, 'a')",
            "X = 3.5", "X = tuple([1, 2])", "X = re.compile('a')", "X = frozen(np.diag([1, 2]))"]
    for src in bad:
        node = next(_module_level(ast.parse(src)))
        assert list(_mutable_makers(node.value)), src
    for src in good:
        node = next(_module_level(ast.parse(src)))
        assert not list(_mutable_makers(node.value)), src
    assert not _immutable({}) and not _immutable([1]) and not _immutable(np.zeros(2))
    assert not _immutable(types.MappingProxyType({"a": (1, np.zeros(2))}))
    assert _immutable(types.MappingProxyType({"a": (1, vgt_sym.validate.frozen(np.zeros(2)))}))
