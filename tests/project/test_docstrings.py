"""Every public symbol has a docstring.

Public: every name in ``slipjax.__all__``, and the public (not underscore) functions and
classes defined in the library's modules (not those they import), and the public
methods of those classes.
"""

import importlib
import inspect
import pkgutil

import slipjax

# every module of the package, found by walking it (a list kept by hand missed new ones)
MODULES = tuple(m.name[len("slipjax."):] for m in pkgutil.walk_packages(slipjax.__path__, "slipjax.")
                if not m.name.endswith("__main__"))


def _documented(obj) -> bool:
    """A docstring written for ``obj``: not inherited, and not the signature that
    ``NamedTuple`` and ``dataclass`` generate (``Name(field, ...)``)."""
    if inspect.isclass(obj):
        doc = vars(obj).get("__doc__")
        if doc and doc.strip().startswith(obj.__name__ + "(") and "\n" not in doc.strip():
            return False
    else:
        doc = getattr(obj, "__doc__", None)
    return bool(doc and doc.strip())


def _defined_here(module):
    for name, obj in vars(module).items():
        if name.startswith("_"):
            continue
        if not (inspect.isfunction(obj) or inspect.isclass(obj)):
            continue
        if getattr(obj, "__module__", None) != module.__name__:
            continue  # imported from elsewhere
        yield name, obj


def _all_symbols():
    out = {}
    for name in slipjax.__all__:
        obj = getattr(slipjax, name)
        if inspect.ismodule(obj) or inspect.isfunction(obj) or inspect.isclass(obj):
            out[f"slipjax.{name}"] = obj
    for mod_name in MODULES:
        module = importlib.import_module(f"slipjax.{mod_name}")
        out[f"slipjax.{mod_name}"] = module
        for name, obj in _defined_here(module):
            out[f"slipjax.{mod_name}.{name}"] = obj
            if inspect.isclass(obj):  # and its public methods
                for m_name, m in vars(obj).items():
                    f = m.__func__ if isinstance(m, (classmethod, staticmethod)) else m
                    if not m_name.startswith("_") and inspect.isfunction(f):
                        out[f"slipjax.{mod_name}.{name}.{m_name}"] = f
    return out


def test_the_public_names_exist():
    for name in slipjax.__all__:
        assert hasattr(slipjax, name), name


def test_public_symbols_have_docstrings():
    missing = sorted(name for name, obj in _all_symbols().items() if not _documented(obj))
    assert not missing, "no docstring: " + ", ".join(missing)

