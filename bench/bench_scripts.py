"""The benchmark scripts (files without a .py suffix) loaded as modules, for the benches that build on
each other: `load("double")` is bench/double's module."""
import importlib.machinery
import importlib.util
import os

HERE = os.path.dirname(os.path.abspath(__file__))


def load(name):
    """bench/NAME as a module (NAME may hold a '/': a script in a subfolder)."""
    loader = importlib.machinery.SourceFileLoader("bench_" + name.replace("/", "_"), os.path.join(HERE, name))
    spec = importlib.util.spec_from_loader(loader.name, loader)
    module = importlib.util.module_from_spec(spec)
    loader.exec_module(module)
    return module
