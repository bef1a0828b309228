"""The type stubs describe the functions the extension module really has."""

import ast
import inspect
from pathlib import Path

import fusiondepth as fd
from fusiondepth import _native

STUB = Path(fd.__file__).with_name("_native.pyi")


def stub_functions():
    tree = ast.parse(STUB.read_text())
    functions = {}
    for node in tree.body:
        if isinstance(node, ast.FunctionDef):
            args = node.args
            functions[node.name] = [a.arg for a in args.posonlyargs + args.args + args.kwonlyargs]
    return functions


def test_every_function_has_a_stub_with_its_parameters():
    stubs = stub_functions()
    runtime = {name for name, obj in vars(_native).items() if callable(obj) and not isinstance(obj, type)}
    assert runtime == set(stubs), runtime ^ set(stubs)
    for name in sorted(runtime):
        params = list(inspect.signature(getattr(_native, name)).parameters)
        assert params == stubs[name], name


def test_calibration_stub_lists_its_members():
    tree = ast.parse(STUB.read_text())
    (cls,) = [n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "Calibration"]
    stubbed = {n.name for n in cls.body if isinstance(n, ast.FunctionDef)}
    public = {n for n in dir(fd.Calibration) if not n.startswith("_")}
    assert stubbed == public, stubbed ^ public
    assert all(getattr(fd, name) is getattr(_native, name) for name in fd.__all__ if name not in ("compat",))
