"""Collectors that execute options."""

from torchrl_dsc.collectors.option_collector import GaussianNoise, OptionCollector

__all__ = ["GaussianNoise", "OptionCollector"]
