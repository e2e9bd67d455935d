"""torchrl_dsc.envs.custom on envs from other packages: MuJoCo's InvertedPendulum-v5 (float64 observations, actions
in [-3, 3]) and dm_control's reacher (float64 everywhere, a RandomState)."""

import io

import pytest
import torch


def test_float64_observations_are_cast_and_actions_scaled():
    """MuJoCo's InvertedPendulum-v5 observes float64 and acts in [-3, 3]: the prepared env gives float32 and takes
    [-1, 1], and DSC's modules act on it (the bare env fails in the first matmul: the collector says why)."""
    from torchrl.envs import GymEnv

    from torchrl_dsc.collectors import OptionCollector
    from torchrl_dsc.envs import GoalBox, prepare_env, reset_observations, task_info_for_env
    from torchrl_dsc.modules import Option, OptionSet, PolicyOverOptions

    raw = GymEnv("InvertedPendulum-v5")
    assert raw.observation_spec["observation"].dtype == torch.float64
    env = prepare_env(raw, max_episode_steps=20)
    spec = env.action_spec
    assert env.observation_spec["observation"].dtype == torch.float32
    assert spec.space.low.tolist() == [-1.0] and spec.space.high.tolist() == [1.0]
    info = task_info_for_env(env, GoalBox([1], low=[0.5]), reset_observations(env, 2))
    g = Option(0, obs_dim=info.obs_dim, action_dim=info.action_dim, goal_test=info.goal_test,
               classifier_indices=info.classifier_indices, is_global=True, hidden=(16,))
    options = OptionSet(g, option_kwargs={"time_budget": 10})
    batch = next(iter(OptionCollector(env, options, PolicyOverOptions(info.obs_dim, hidden=(16,)),
                                      frames_per_batch=5, total_frames=5)))
    assert batch["primitive", "next", "observation"].dtype == torch.float32
    with pytest.raises(TypeError, match="DoubleToFloat"):
        OptionCollector(GymEnv("InvertedPendulum-v5"), options, None, frames_per_batch=1)


def test_dm_control_float64_everywhere_and_its_random_state():
    """dm_control's reacher: float64 observations (joined by CatTensors), reward and action are cast; its task's
    RandomState is checkpointed and restored."""
    from torchrl.envs import CatTensors, DMControlEnv, TransformedEnv

    from torchrl_dsc.checkpoint import env_rng_note, env_rng_state, set_env_rng_state
    from torchrl_dsc.envs import prepare_env

    base = TransformedEnv(DMControlEnv("reacher", "easy"),
                          CatTensors(["position", "to_target", "velocity"], "observation"))
    env = prepare_env(base, max_episode_steps=10)
    td = env.rollout(3)
    assert td["next", "observation"].dtype == td["next", "reward"].dtype == torch.float32
    assert td["next", "observation"].shape == (3, 6)
    state = env_rng_state(env)
    first = env.reset()["observation"]
    set_env_rng_state(env, torch.load(_saved(state), weights_only=True))
    assert torch.equal(env.reset()["observation"], first) and env_rng_note([env]) == "saved"


def _saved(obj):
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    buffer.seek(0)
    return buffer
