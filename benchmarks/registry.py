"""The benchmark's algorithms: name -> adapter class, filled by ``@register`` in :mod:`benchmarks.adapters`.

A new algorithm is one adapter class decorated with ``@register("name", "Label")`` in a module of
``benchmarks/adapters/`` (imported by its ``__init__``) and one ``[name]`` section of
``configs/algorithms.toml``.
"""

from __future__ import annotations

ADAPTERS: dict[str, type] = {}


def register(name: str, label: str):
    """Class decorator: make ``cls`` the adapter of ``--algos name``, shown as ``label`` in reports."""
    def wrap(cls: type) -> type:
        if name in ADAPTERS:
            raise ValueError(f"algorithm {name!r} registered twice ({ADAPTERS[name].__name__}, {cls.__name__})")
        cls.name, cls.label = name, label
        ADAPTERS[name] = cls
        return cls
    return wrap


def adapters() -> dict[str, type]:
    """Every registered adapter (importing :mod:`benchmarks.adapters` registers them)."""
    import benchmarks.adapters  # noqa: F401

    return ADAPTERS


def algorithm_names() -> list[str]:
    """Names accepted by ``--algos``."""
    return list(adapters())


def label(name: str) -> str:
    """Display name of an algorithm."""
    return adapters()[name].label
