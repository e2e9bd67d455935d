# @package _global_
# The original code's regime (its DDPGAgentClass.py and model.py): a_t = pi(s_t) + eps_t * x_t, x_t an
# Ornstein-Uhlenbeck process (sigma 0.2, theta 0.15, dt 0.01), eps_t from 1.0 down by 1e-5 per step to 0 (options
# 2e-5, starting at the global agent's eps), and critic L2 weight decay 1e-2.
agent:
  noise_type: ou
  noise_sigma_init: 1.0
  noise_sigma_end: 0.0
  noise_annealing_steps: 100000
  ou_sigma: 0.2
  ou_theta: 0.15
  ou_dt: 0.01
  critic_weight_decay: 0.01
