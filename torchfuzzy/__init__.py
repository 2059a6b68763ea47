"""torchfuzzy: fractional-order Takagi-Sugeno fuzzy multi-models in PyTorch."""

__version__ = "0.1.0"

__all__ = ["__version__"]
