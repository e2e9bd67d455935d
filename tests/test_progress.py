"""Issue 21 (the progress bar of 5000-step episodes): it moves within an episode, says what the run does first,
measures the current speed over a recent window, labels the evaluation's success, keeps an ETA from the steps left,
and counts goal hits and key pickups of the training episodes."""

import io
import types

import pytest
import torch
from conftest import tiny_config

from torchrl_dsc.progress import WINDOW_S, TrainingProgress, describe_start
from torchrl_dsc.trainer import Trainer


class _Source:
    """What the bar reads from a trainer, set by hand."""

    def __init__(self, key=None):
        self.episode = self.episode_steps = self.total_steps = self.goal_hits = self.key_pickups = 0
        self.last_eval_success = None
        self.skills = 0
        self._key = key

    def key_in_hand(self):
        return self._key


def _cfg(**kw):
    return tiny_config(**{"episodes": 300, "task.max_episode_steps": 5000, "progress": False, **kw})


def test_the_first_line_says_what_happens():
    assert describe_start(_cfg(), 0) == ("episode 1 of 300: collecting, up to 5,000 steps per episode, first "
                                         "evaluation after episode 1, checkpoints every 10 minutes and at the end")
    resumed = describe_start(_cfg(eval_interval=5, checkpoint_interval=25), 12)
    assert resumed.startswith("episode 13 of 300") and "first evaluation after episode 15" in resumed
    assert "every 25 episodes and every 10 minutes" in resumed


def test_the_bar_moves_within_an_episode_and_shows_the_counts():
    shown = io.StringIO()
    bar = TrainingProgress(_cfg(progress=True), src := _Source(key=True), interval=0.5, file=shown)
    assert "episode 1 of 300: collecting" in shown.getvalue()  # at once, before any step
    try:
        src.episode_steps = src.total_steps = 1200
        src.goal_hits, src.key_pickups, src.skills, src.last_eval_success = 2, 3, 1, 0.25
        bar.refresh(1e9)
        assert bar._bar.n == pytest.approx(0.24)  # 1200 of 5000 steps into episode 1
        text = bar._bar.postfix
        assert "step 1,200/5,000 of episode 1" in text
        assert "train goals 2 keys 4" in text  # the key in hand counts for the current episode
        assert "skills 1" in text and "eval_success=0.25" in text
        assert "0.2/300 ep" in shown.getvalue()
    finally:
        bar.close()


def test_steps_per_s_is_the_recent_speed_and_the_eta_follows_the_steps():
    src = _Source()
    bar = TrainingProgress(_cfg(), src)
    now = 0.0
    for _ in range(60):  # one minute at 10 steps/s
        now += 1.0
        src.total_steps += 10
        src.episode_steps += 10
        bar.steps_per_s(now)
    for _ in range(int(WINDOW_S) + 5):  # then 100 steps/s
        now += 1.0
        src.total_steps += 100
        src.episode_steps += 100
        rate = bar.steps_per_s(now)
    assert rate == pytest.approx(100.0)  # a cumulative average would say ~30
    # Time spent in episode ends (evaluation, checkpoints) is off the speed clock, and costs the ETA per episode.
    bar.episode_ended(5000, 30.0)
    src.episode, src.episode_steps = 1, 0
    now += 30.0
    assert bar.steps_per_s(now) == pytest.approx(100.0)
    eta = bar.eta_s(100.0)
    assert eta == pytest.approx(299 * 5000 / 100.0 + 299 * 30.0)
    # At a constant speed, the ETA falls by the time that passes.
    src.episode_steps += 1000
    src.total_steps += 1000
    assert bar.eta_s(100.0) == pytest.approx(eta - 10.0)


def test_the_trainer_counts_key_pickups_and_goal_hits(tmp_path):
    """A key next to the start: the count of training episodes in which has_key went 0 -> 1 is the env's own."""
    torch.set_num_threads(1)
    cfg = tiny_config(episodes=4, seed=0,
                      **{"task.layout": "######|#SK.L#|#....#|######", "task.max_episode_steps": 30})
    trainer = Trainer(cfg, tmp_path)
    assert trainer.key_in_hand() is False
    core = trainer.env.core
    advance = core._advance
    picked = []

    def watching(self, action):
        had = self._has_key
        out = advance(action)
        if had == 0.0 and self._has_key == 1.0:
            picked.append(True)
        return out
    core._advance = types.MethodType(watching, core)
    ends = []
    end_episode = trainer._end_episode

    def counting(nxt):
        ends.append(bool(nxt.get("terminated").any()))
        return end_episode(nxt)
    trainer._end_episode = counting
    trainer.train()
    assert trainer.key_pickups == len(picked) >= 1
    assert trainer.goal_hits == sum(ends)
