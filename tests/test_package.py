import re

import torchrl_dsc


def test_version_is_pep440():
    assert re.fullmatch(r"\d+\.\d+\.\d+(\.dev\d+|rc\d+|a\d+|b\d+)?", torchrl_dsc.__version__)


def test_version_matches_distribution_metadata():
    from importlib.metadata import version

    assert version("torchrl-dsc") == torchrl_dsc.__version__
