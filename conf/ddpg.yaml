# The paper's flat baseline: the global option's DDPG alone (Table 2), same env, noise, evaluation and metrics.
defaults:
  - dsc
  - _self_

method: ddpg
options:
  enabled: false
