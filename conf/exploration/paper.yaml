# @package _global_
# The paper's exploration (section 4.1): a_t = pi(s_t) + N(0, eps_t), eps_t 1.0 -> 0.1 over 100k steps of the global
# option (options twice as fast, each starting at the global option's eps), critic without weight decay (Table 2).
agent:
  noise_type: gaussian
  noise_sigma_init: 1.0
  noise_sigma_end: 0.1
  noise_annealing_steps: 100000
  critic_weight_decay: 0.0
