"""The package version (one place; ``gridvision.__version__`` re-exports it)."""

__version__ = "0.2.0"
__all__ = ["__version__"]
