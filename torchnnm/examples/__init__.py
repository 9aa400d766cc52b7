"""Built-in example model files, addressable by name (e.g. ``twodof``)."""
from __future__ import annotations

from importlib import resources
from pathlib import Path


def list_examples() -> list[str]:
    """Names of the built-in example models."""
    folder = resources.files(__name__)
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def example_path(name: str) -> Path:
    """Path of the built-in example model ``name``; ``KeyError`` lists the valid names."""
    if name not in list_examples():
        raise KeyError(f"no built-in example {name!r}; available: {list_examples()}")
    return Path(str(resources.files(__name__) / f"{name}.toml"))
