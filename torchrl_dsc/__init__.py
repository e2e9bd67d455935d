"""torchrl-dsc: Deep Skill Chaining (Bagaria & Konidaris, ICLR 2020) as composable TorchRL parts."""

__version__ = "0.1.0.dev0"

__all__ = ["__version__"]
