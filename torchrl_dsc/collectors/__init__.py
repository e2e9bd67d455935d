"""Collectors that execute options, and their exploration noise."""

from torchrl_dsc.collectors.noise import GaussianNoise, OUNoise
from torchrl_dsc.collectors.option_collector import OptionCollector

__all__ = ["GaussianNoise", "OUNoise", "OptionCollector"]
