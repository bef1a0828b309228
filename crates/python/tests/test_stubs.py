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


def stub_members(name):
    tree = ast.parse(STUB.read_text())
    (cls,) = [n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == name]
    return {n.name for n in cls.body if isinstance(n, ast.FunctionDef)}


def test_calibration_stub_lists_its_members():
    stubbed = stub_members("Calibration")
    public = {n for n in dir(fd.Calibration) if not n.startswith("_")}
    assert stubbed == public, stubbed ^ public
    assert all(getattr(fd, name) is getattr(_native, name) for name in fd.__all__ if name not in ("compat", "data"))


def test_kitti_triplets_stub_lists_its_members_and_parameters():
    stubbed = stub_members("KittiTriplets")
    cls = _native.KittiTriplets
    public = {n for n in dir(cls) if not n.startswith("_")}
    assert {n for n in stubbed if not n.startswith("_")} == public, stubbed ^ public
    assert all(hasattr(cls, n) for n in stubbed)
    tree = ast.parse(STUB.read_text())
    (node,) = [n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "KittiTriplets"]
    (init,) = [n for n in node.body if isinstance(n, ast.FunctionDef) and n.name == "__init__"]
    args = init.args
    stub_params = [a.arg for a in args.posonlyargs + args.args + args.kwonlyargs][1:]
    runtime = inspect.signature(cls)
    assert list(runtime.parameters) == stub_params
    defaults = [ast.literal_eval(d) for d in args.defaults + [d for d in args.kw_defaults if d is not None]]
    runtime_defaults = [p.default for p in runtime.parameters.values() if p.default is not inspect.Parameter.empty]
    # PyO3 writes a tuple default as `...` in the signature.
    assert len(runtime_defaults) == len(defaults)
    assert all(r is Ellipsis or r == d for r, d in zip(runtime_defaults, defaults)), (runtime_defaults, defaults)
    from fusiondepth.data import KittiTriplets

    assert KittiTriplets is cls and KittiTriplets.__module__ == "fusiondepth.data"
