# A flat TD3 baseline on the same env factory, noise family, evaluation protocol and metric names.
defaults:
  - dsc
  - _self_

method: td3
agent:
  algorithm: td3
options:
  enabled: false
