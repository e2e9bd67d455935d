"""The figures of torchrl_dsc.plotting and recipes/plot.py, on small synthetic run directories."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from matplotlib.collections import LineCollection, PathCollection, PolyCollection
from matplotlib.patches import Circle

from torchrl_dsc import plotting as P
from torchrl_dsc.checkpoint import save_checkpoint
from torchrl_dsc.envs import task_info
from torchrl_dsc.modules.initiation import InitiationClassifier
from torchrl_dsc.plotting.maps import _evaluate_classifier, _grid
from torchrl_dsc.trainer import METRICS

REPO = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


# ------------------------------------------------------------------------------------------------ builders
@pytest.fixture(scope="module")
def point_maze():
    return task_info("point_maze")


@pytest.fixture(scope="module")
def four_rooms():
    return task_info("four_rooms_key")


def _states(info, centre, n=30, spread=1.0, has_key=None, seed=0):
    rng = np.random.default_rng(seed)
    s = np.tile(np.asarray(info.start_observations[0], dtype=np.float32), (n, 1))
    ix, iy = info.map_indices
    s[:, ix] = centre[0] + rng.normal(0.0, spread, n)
    s[:, iy] = centre[1] + rng.normal(0.0, spread, n)
    if has_key is not None:
        s[:, info.observation_names.index("has_key")] = has_key
    return torch.as_tensor(s)


def _classifier(info, centre, **kw):
    return InitiationClassifier(info.classifier_indices).fit_one_class(_states(info, centre, **kw))


def _option_entry(clf, parent, positives):
    state = {f"initiation_classifier.{k}": v for k, v in clf.state_dict().items()}
    state["positive_states"] = positives
    state["negative_states"] = torch.zeros(0, positives.shape[1])
    return {"parent": parent, "phase": 2, "state": state}


def write_metrics(run_dir: Path, episodes: int, eval_every: int = 2, options_at=(), seed: int = 0,
                  flat: bool = False):
    """``train/return = -100 + episode + seed``, evaluations every ``eval_every`` episodes, skills appearing at
    the episodes in ``options_at`` (an option pending from the start unless ``flat``)."""
    with open(run_dir / "metrics.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=METRICS)
        w.writeheader()
        for e in range(1, episodes + 1):
            evaluated = e % eval_every == 0
            w.writerow({
                "episode": e, "steps": 10 * e, "train/return": -100.0 + e + seed, "train/success": 0.0,
                "train/length": 10, "eval/return": -50.0 + e if evaluated else float("nan"),
                "eval/success": float(e >= 6) if evaluated else float("nan"),
                "options/count": sum(e >= a for a in options_at), "options/pending": 0 if flat else 1,
                "policy_over_options/epsilon": 0.1, "time/steps_per_s": 100.0, "time/wall": float(e),
            })


def make_run(run_dir: Path, info, *, n_options: int = 2, episodes: int = 12, seed: int = 0,
             trajectories: bool = True, method: str = "dsc", overrides: list[str] | None = None,
             config: dict | None = None, has_key: float | None = None) -> Path:
    """A run directory as the Trainer writes it, with ``n_options`` fitted classifiers near the goal; a flat
    run (``options.enabled`` false) when ``method`` is not dsc. ``config`` entries update the stored config."""
    run_dir.mkdir(parents=True, exist_ok=True)
    flat = method != "dsc"
    write_metrics(run_dir, episodes, options_at=[3, 7][:n_options], seed=seed, flat=flat)
    goal = np.asarray(info.map.goal, float)
    start = np.asarray(info.map.starts[0], float)
    centres = [goal + (start - goal) * f for f in np.linspace(0.0, 0.8, max(n_options, 1))][:n_options]
    options = [{"parent": -1, "phase": 2, "state": {"positive_states": torch.zeros(0, info.obs_dim)}}]
    for i, c in enumerate(centres):  # option 1 targets the goal (parent -1), option i + 1 targets option i
        pos = _states(info, c, seed=i, has_key=has_key)
        clf = InitiationClassifier(info.classifier_indices).fit_one_class(pos)
        options.append(_option_entry(clf, -1 if i == 0 else i, pos))
    cfg = {"task": {"name": info.name, "layout": None, "cell_size": None, "buffer_length": 20},
           "method": method, "seed": seed, "options": {"enabled": not flat, "max_skills": None},
           "agent": {"tau": 0.01}, "policy_over_options": {"eps": 50_000}, "num_threads": 1, "episodes": episodes}
    for key, value in (config or {}).items():
        node = cfg
        *parents, leaf = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    payload = {"task": info.name, "method": method, "config": cfg, "agent": {"options": options}}
    save_checkpoint(run_dir / "checkpoint.pt", payload)
    summary = {"task": info.name, "method": method, "seed": seed, "episodes": episodes,
               "final_eval_success": 1.0, "best_eval_success": 1.0, "episodes_to_0.8_eval_success": 6,
               "options": n_options, "wall_time_s": 100.0 + seed}
    (run_dir / "summary.json").write_text(json.dumps(summary))
    if trajectories:
        torch.save([_trajectory(info, s, n_options) for s in range(info.n_starts)], run_dir / "eval_trajectories.pt")
    if overrides is not None:
        (run_dir / ".hydra").mkdir(exist_ok=True)
        (run_dir / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in overrides))
    return run_dir


def _trajectory(info, start_index, n_options, steps=30):
    start = np.asarray(info.map.starts[start_index], float)
    path = np.linspace(start, np.asarray(info.map.goal, float), steps + 1)
    obs = np.tile(np.asarray(info.start_observations[start_index], np.float32), (steps + 1, 1))
    obs[:, list(info.map_indices)] = path
    options = np.zeros(steps, dtype=np.int64)
    for k in range(n_options, 0, -1):  # then the learned options, option 1 (which reaches the goal) last
        options[steps - k * steps // (n_options + 1):] = k
    return {"start_index": start_index, "return": -float(steps), "success": True,
            "observations": torch.from_numpy(obs), "options": torch.from_numpy(options)}


def data_axes(fig):
    """Axes holding a panel (not colorbars)."""
    return [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]


def assert_png(path: Path, min_bytes: int = 5_000):
    data = Path(path).read_bytes()
    assert data[:8] == PNG_MAGIC and len(data) > min_bytes, f"{path}: {len(data)} bytes"


def title(fig) -> str:
    """The figure's title on one line (it is wrapped to the figure's width)."""
    return " ".join(fig.get_suptitle().split())


def assert_integer_episode_ticks(ax):
    ax.figure.canvas.draw()
    ticks = [t for t in ax.get_xticks() if ax.get_xlim()[0] <= t <= ax.get_xlim()[1]]
    assert ticks and all(float(t).is_integer() for t in ticks), ticks


def assert_not_below_zero(ax, top: float | None = None):
    lo, hi = ax.get_ylim()
    assert lo == 0.0, ax.get_ylim()
    if top is not None:
        assert hi <= top, ax.get_ylim()
    ax.figure.canvas.draw()
    assert all(t >= 0 for t in ax.get_yticks() if lo <= t <= hi)


# ------------------------------------------------------------------------------------------ initiation sets
def test_initiation_sets_one_panel_per_option(point_maze, tmp_path):
    clfs = [_classifier(point_maze, (0.0, 8.0)), _classifier(point_maze, (4.0, 4.0), seed=1),
            _classifier(point_maze, (4.0, 0.0), seed=2)]
    fig = P.plot_initiation_sets(point_maze, clfs, path=tmp_path / "init.png", svg=True)
    assert len(data_axes(fig)) == 3
    assert_png(tmp_path / "init.png")
    assert (tmp_path / "init.svg").stat().st_size > 0
    assert "Point-Maze" in fig.get_suptitle()
    ax = data_axes(fig)[0]
    assert ax.get_xlabel() == "x" and ax.get_ylabel() == "y"
    assert [a.get_title() for a in data_axes(fig)] == ["option 1", "option 2", "option 3"]
    # the image is the classifier on the grid: red (1) near the option's centre, outside (0) far from it
    img = ax.images[0].get_array()
    xmin, xmax, ymin, ymax = point_maze.map.extent
    assert img.shape[0] > 50 and img.shape[1] > 50
    col = int((0.0 - xmin) / (xmax - xmin) * img.shape[1])
    row = int((8.0 - ymin) / (ymax - ymin) * img.shape[0])
    # the pixel's centre, as a state of the task: the image shows what the classifier says there
    x = xmin + (col + 0.5) * (xmax - xmin) / img.shape[1]
    y = ymin + (row + 0.5) * (ymax - ymin) / img.shape[0]
    state = torch.as_tensor(point_maze.start_observations[:1]).clone()
    state[0, 0], state[0, 1] = x, y
    assert img[row, col] == int(clfs[0](state)[0])
    assert img[:row].sum() + img[row:].sum() > 0  # the set shows somewhere
    assert img[int((-5.0 - ymin) / (ymax - ymin) * img.shape[0]), col] == 0
    assert fig.legends, "the figure has a legend"


def test_grid_membership_matches_the_classifier(point_maze):
    one = _classifier(point_maze, (0.0, 8.0))
    two = InitiationClassifier(point_maze.classifier_indices).fit_two_class(
        _states(point_maze, (0.0, 8.0)), _states(point_maze, (8.0, 0.0), seed=3))
    xs, ys = _grid(point_maze.map.extent, 40)
    gx, gy = np.meshgrid(xs, ys)
    obs = torch.as_tensor(np.tile(point_maze.start_observations[0], (gx.size, 1)))
    obs[:, 0], obs[:, 1] = torch.as_tensor(gx.ravel()), torch.as_tensor(gy.ravel())
    for clf in (one, two):
        inside, decision = _evaluate_classifier(clf, point_maze, xs, ys, None, None)
        assert np.array_equal(inside.ravel(), clf(obs).numpy())
        assert np.allclose(decision.ravel(), clf.decision_function(obs).numpy(), atol=1e-5)
        assert 0 < inside.sum() < inside.size


def test_initiation_sets_wrap_into_rows(point_maze):
    clfs = [_classifier(point_maze, (0.0, 8.0), seed=i) for i in range(5)]
    fig = P.plot_initiation_sets(point_maze, clfs, max_cols=3, resolution=40)
    rows = {ax.get_subplotspec().rowspan.start for ax in data_axes(fig)}
    assert len(data_axes(fig)) == 5 and rows == {0, 1}


def test_four_rooms_has_a_row_per_has_key_value(four_rooms, tmp_path):
    assert four_rooms.classifier_indices == (0, 1, 2)
    assert P.has_key_index(four_rooms) == 2 and P.has_key_index(task_info("point_maze")) is None
    lock, key = np.asarray(four_rooms.map.lock, float), np.asarray(four_rooms.map.key, float)
    near_lock = _classifier(four_rooms, lock, has_key=1.0)
    near_key = _classifier(four_rooms, key, has_key=0.0, seed=1)
    fig = P.plot_initiation_sets(four_rooms, [near_lock, near_key], resolution=60, path=tmp_path / "fr.png")
    axes = data_axes(fig)
    assert len(axes) == 4
    at = {(ax.get_subplotspec().rowspan.start, ax.get_subplotspec().colspan.start): ax for ax in axes}
    assert set(at) == {(0, 0), (0, 1), (1, 0), (1, 1)}  # rows: has_key 0, 1; columns: options
    assert at[0, 0].get_ylabel().startswith("has_key = 0") and at[1, 0].get_ylabel().startswith("has_key = 1")
    assert [at[0, c].get_title() for c in (0, 1)] == ["option 1", "option 2"] and at[1, 0].get_title() == ""
    assert "Four Rooms" in title(fig) and "has_key = 1" in title(fig)
    assert_png(tmp_path / "fr.png")
    # the has_key feature is really set: the lock option holds (much) more of the map with the key than without
    assert at[1, 0].images[0].get_array().sum() > at[0, 0].images[0].get_array().sum()
    assert at[0, 1].images[0].get_array().sum() > at[1, 1].images[0].get_array().sum()
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "key" in labels and any("lock" in lab for lab in labels)
    for ax in axes:  # key and lock marked in every panel
        marks = {tuple(np.round(np.ravel(ln.get_xydata())[:2], 3)) for ln in ax.lines if len(ln.get_xdata()) == 1}
        assert tuple(np.round(key, 3)) in marks and tuple(np.round(lock, 3)) in marks


def test_four_rooms_run_writes_key_rows_to_any_path(four_rooms, tmp_path):
    run_dir = make_run(tmp_path / "four_rooms_key_dsc_seed0", four_rooms, n_options=2, has_key=1.0)
    written = P.plot_run(run_dir, figures=["initiation_sets"])
    assert set(written) == {"initiation_sets"}
    assert written["initiation_sets"] == run_dir / "plots" / "initiation_sets.png"
    assert_png(written["initiation_sets"])
    fig = P.run_figure(run_dir, "initiation_sets")
    rows = sorted({ax.get_subplotspec().rowspan.start for ax in data_axes(fig)})
    assert len(data_axes(fig)) == 4 and rows == [0, 1]
    target = tmp_path / "figures" / "four_rooms_key_dsc_seed0_initiation_sets.png"
    proc = subprocess.run([sys.executable, str(REPO / "recipes" / "plot.py"), str(run_dir), "--out", str(target)],
                          capture_output=True, text=True, timeout=120, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    assert_png(target)
    assert sorted(p.name for p in target.parent.iterdir()) == [target.name]  # that one figure only
    bad = subprocess.run([sys.executable, str(REPO / "recipes" / "plot.py"), str(run_dir), "--out",
                          str(tmp_path / "figure.png")], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert bad.returncode == 2 and "--only" in bad.stderr


def test_no_learned_options_gives_an_empty_state_figure(point_maze, tmp_path):
    fig = P.plot_initiation_sets(point_maze, [], path=tmp_path / "empty.png")
    assert len(data_axes(fig)) == 1
    assert "no learned options" in data_axes(fig)[0].get_title()
    assert_png(tmp_path / "empty.png")


def test_unfitted_classifier_and_reacher_circles(point_maze):
    fig = P.plot_initiation_sets(point_maze, {"fresh": InitiationClassifier((0, 1))})
    assert any("not fitted" in t.get_text() for t in data_axes(fig)[0].texts)
    reacher = task_info("reacher")
    clf = InitiationClassifier(reacher.classifier_indices).fit_one_class(
        _states(reacher, reacher.map.goal, spread=0.02))
    fig = P.plot_initiation_sets(reacher, [clf], resolution=40)
    ax = data_axes(fig)[0]
    assert len(data_axes(fig)) == 1 and ax.images
    rings = [p for p in ax.patches if isinstance(p, Circle) and not p.get_fill()]
    assert any(math.isclose(p.get_radius(), reacher.map.circles[0][2]) for p in rings)
    assert ax.get_xlabel() == "finger_x"


# ------------------------------------------------------------------------------------------ trajectories
def test_trajectories_coloured_by_option_and_ending_at_the_marker(tmp_path):
    e_maze = task_info("point_e_maze")
    trajs = [_trajectory(e_maze, s, 2) for s in range(e_maze.n_starts)]
    fig = P.plot_trajectories(e_maze, trajs, path=tmp_path / "traj.png")
    ax = data_axes(fig)[0]
    assert len(data_axes(fig)) == 1
    assert_png(tmp_path / "traj.png")
    colours = {tuple(np.round(c, 3)) for coll in ax.collections if isinstance(coll, PathCollection)
               for c in coll.get_facecolors()[:, :3]}
    assert (0.0, 0.0, 0.0) in colours  # the global option in black
    assert len(colours) == 3  # global, option 1, option 2
    lines = [c for c in ax.collections if isinstance(c, LineCollection)]
    assert len(lines) == 2  # one per rollout: a segment per step, coloured by its option
    ends = [ln for ln in ax.lines if ln.get_marker() == "s"]
    for segments, traj, end in zip(lines, trajs, ends):
        segs = segments.get_segments()
        assert len(segs) == 30
        last = traj["observations"][-1, :2].numpy()
        assert np.allclose(segs[-1][1], last) and np.allclose(end.get_xydata()[0], last)
        assert {tuple(np.round(c[:3], 3)) for c in segments.get_colors()} == colours
    assert "2/2 reached the goal" in ax.get_title()
    assert "Point E-Maze" in fig.get_suptitle()
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels[:4] == ["global option (primitive actions)", "option 1", "option 2", "end of rollout"]


def test_trajectories_empty(point_maze):
    fig = P.plot_trajectories(point_maze, [])
    assert any("no test rollouts" in t.get_text() for t in data_axes(fig)[0].texts)


# ------------------------------------------------------------------------------------------ curves
def _rows(values, key="eval/return"):
    return [{"episode": i + 1, key: v} for i, v in enumerate(values)]


def test_median_iqr_values():
    nan = float("nan")
    runs = [_rows([nan, -10.0, -4.0]), _rows([nan, -20.0, -2.0]), _rows([nan, -30.0, 0.0]), _rows([nan, -60.0])]
    s = P.median_iqr(runs, "eval/return")
    assert s.episodes.tolist() == [2.0, 3.0] and s.count.tolist() == [4, 3]
    assert s.median.tolist() == [-25.0, -2.0]
    assert s.q25.tolist() == [-37.5, -3.0] and s.q75.tolist() == [-17.5, -1.0]  # numpy's linear percentiles
    # a trailing mean over each run's last 2 values first
    s = P.median_iqr(runs[:3], "eval/return", smooth=2)
    assert s.median.tolist() == [-20.0, -11.0]
    # episodes held by fewer than half the runs are left out
    assert P.median_iqr([_rows([1.0, 2.0, 3.0]), _rows([1.0])], "eval/return").episodes.tolist() == [1, 2, 3]
    assert P.median_iqr([_rows([1.0, 2.0]), _rows([1.0]), _rows([1.0])], "eval/return").episodes.tolist() == [1]


def test_learning_curves_median_iqr_band_and_nan_skipped(tmp_path):
    nan = float("nan")
    dsc = [_rows([nan, -10.0, nan, -4.0]), _rows([nan, -20.0, nan, -2.0]), _rows([nan, -30.0, nan, 0.0])]
    ddpg = [{"episode": [1, 2, 3, 4], "eval/return": [nan, -40.0, nan, -40.0]}]  # a mapping of columns
    fig = P.plot_learning_curves({"dsc": dsc, "ddpg": ddpg}, key="eval/return", task="point_maze",
                                 path=tmp_path / "lc.png")
    ax = data_axes(fig)[0]
    assert len(data_axes(fig)) == 1 and len(ax.lines) == 2
    assert list(ax.lines[0].get_xdata()) == [2.0, 4.0]
    assert list(ax.lines[0].get_ydata()) == [-20.0, -2.0]
    assert list(ax.lines[1].get_ydata()) == [-40.0, -40.0]
    assert ax.lines[0].get_linestyle() != ax.lines[1].get_linestyle()
    bands = [c for c in ax.collections if isinstance(c, PolyCollection)]
    assert len(bands) == 1  # one seed of ddpg: no band
    ys = bands[0].get_paths()[0].vertices[:, 1]
    assert np.isclose(ys.min(), -25.0) and np.isclose(ys.max(), -1.0)  # the IQR: inside the data, never above 0
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels == ["dsc (3 seeds)", "ddpg (1 seed)", "25th-75th percentile over seeds"]
    assert ax.get_xlabel() == "episode" and "Point-Maze" in fig.get_suptitle()
    assert "median over seeds" in title(fig) and "no smoothing" in title(fig)
    assert_integer_episode_ticks(ax)
    assert_png(tmp_path / "lc.png")


def test_success_axis_within_0_1_and_smoothing_stated():
    runs = [_rows([0.0, 0.0, 1.0, 1.0], "eval/success"), _rows([0.0, 1.0, 1.0, 1.0], "eval/success")]
    fig = P.plot_learning_curves({"dsc": runs}, key="eval/success", smooth=2)
    ax = data_axes(fig)[0]
    assert_not_below_zero(ax, top=1.05)
    assert_integer_episode_ticks(ax)
    assert list(ax.lines[0].get_ydata()) == [0.0, 0.25, 0.75, 1.0]  # median of the two trailing means
    assert "last 2 evaluations" in title(fig)
    assert "?" not in fig.get_suptitle() and fig.get_suptitle().startswith("Learning curves")


def test_identical_curves_stay_visible_and_are_named():
    runs = [_rows([0.0, 0.0, 0.5], "eval/success")]
    fig = P.plot_learning_curves({"ddpg": runs, "td3": [list(runs[0])]}, key="eval/success")
    ax = data_axes(fig)[0]
    first, second = ax.lines
    assert np.array_equal(first.get_ydata(), second.get_ydata())
    assert first.get_linewidth() > second.get_linewidth() and second.get_zorder() > first.get_zorder()
    assert first.get_linestyle() == "-" and second.get_linestyle() == "--"
    assert ax.get_title().endswith("same curve: td3 = ddpg")
    fig = P.plot_learning_curves({"ddpg": runs, "dsc[policy_over_options.eps_annealing_decisions=400]": runs})
    assert all(len(line) <= 52 for line in data_axes(fig)[0].get_title().splitlines())


def test_learning_curves_of_one_run(tmp_path, point_maze):
    run = P.load_run(make_run(tmp_path / "run", point_maze))
    fig = P.plot_learning_curves({"dsc": [run]}, key=("eval/return", "eval/success", "train/return"))
    assert len(data_axes(fig)) == 3
    assert all(len(ax.lines) == 1 for ax in data_axes(fig))
    assert list(data_axes(fig)[0].lines[0].get_xdata()) == [2, 4, 6, 8, 10, 12]
    fig = P.plot_learning_curves({"dsc": [_rows([float("nan")] * 3)]})
    assert any("no eval/success" in t.get_text() for t in data_axes(fig)[0].texts)


def test_skills_over_time_median_from_zero_and_flat_runs_left_out(tmp_path, point_maze):
    runs = [_rows([0, 1, 1, 2], "options/count"), _rows([0, 0, 1, 3], "options/count"),
            _rows([0, 2, 2, 4], "options/count")]
    fig = P.plot_skills_over_time(runs, task="four_rooms_key", path=tmp_path / "skills.png")
    ax = data_axes(fig)[0]
    median = [ln for ln in ax.lines if ln.get_label().startswith("median")]
    assert len(median) == 1 and list(median[0].get_ydata()) == [0, 1, 1, 3]
    assert len(ax.lines) == 4  # three seeds and the median
    assert "Four Rooms" in fig.get_suptitle() and ax.get_ylabel().startswith("learned skills")
    assert_not_below_zero(ax)
    ax.figure.canvas.draw()
    assert all(float(t).is_integer() for t in ax.get_yticks())
    assert_integer_episode_ticks(ax)
    assert_png(tmp_path / "skills.png")
    dsc = P.load_run(make_run(tmp_path / "dsc", point_maze))
    flat = P.load_run(make_run(tmp_path / "ddpg", point_maze, method="ddpg", n_options=0))
    assert dsc.learns_skills and not flat.learns_skills
    fig = P.plot_skills_over_time({"dsc": [dsc], "ddpg": [flat]})
    assert [t.get_text() for t in data_axes(fig)[0].get_legend().get_texts()] == ["dsc (1 seed)"]


def test_ablation_median_and_iqr_over_seeds(tmp_path):
    def run(*returns):
        return _rows(list(returns), "train/return")

    groups = {4: [run(-10.0, -6.0), run(-4.0, -4.0)], 1: [run(-20.0, -20.0)], 2: [run(-9.0, -11.0), run(-5.0)]}
    table = P.ablation_table(groups)
    assert [r["value"] for r in table] == [1, 2, 4]
    assert [r["median"] for r in table] == [-20.0, -7.5, -6.0]
    assert [(r["q25"], r["q75"]) for r in table] == [(-20.0, -20.0), (-8.75, -6.25), (-7.0, -5.0)]
    assert [r["std"] for r in table] == [0.0, 2.5, 2.0] and [r["n"] for r in table] == [1, 2, 2]
    fig = P.plot_ablation(groups, xlabel="options.max_skills", task="point_maze", path=tmp_path / "abl.png")
    ax = data_axes(fig)[0]
    assert list(ax.lines[0].get_xdata()) == [1.0, 2.0, 4.0]
    assert list(ax.lines[0].get_ydata()) == [-20.0, -7.5, -6.0]
    assert ax.get_xlabel() == "options.max_skills" and "median" in title(fig)
    assert_png(tmp_path / "abl.png")
    fig = P.plot_ablation({"a": [run(1.0)], "b": [run(3.0)]}, xlabel="variant")  # categories
    assert [t.get_text() for t in data_axes(fig)[0].get_xticklabels()] == ["a", "b"]


# ------------------------------------------------------------------------------------------ runs and groups
def test_load_and_find_runs(tmp_path, point_maze):
    root = tmp_path / "multirun"
    for job, skills in ((0, 1), (1, 2), (10, 4)):
        make_run(root / f"{job}_seed{job}", point_maze, seed=job,
                 overrides=["+task=point_maze", f"options.max_skills={skills}", f"seed={job}"])
    (root / "multirun.yaml").write_text("hydra: {}\n")
    runs = P.find_runs(root)
    assert [r.name for r in runs] == ["0_seed0", "1_seed1", "10_seed10"]
    assert [r.value("options.max_skills") for r in runs] == [1, 2, 4]
    assert runs[0].overrides == {"task": "point_maze", "options.max_skills": 1, "seed": 0}
    assert runs[2].value("task.buffer_length") == 20  # not overridden: the checkpoint's config
    assert runs[0].method == "dsc" and runs[0].task == "point_maze" and runs[1].seed == 1
    assert runs[0].wall_time == 100.0
    eval_return = runs[0].column("eval/return")
    assert math.isnan(eval_return[0]) and eval_return[1] == -48.0
    assert P.find_runs(root / "1_seed1")[0].name == "1_seed1"


def test_task_and_method_from_hydra_paths_and_names(tmp_path):
    bare = tmp_path / "outputs" / "td3" / "point_e_maze" / "seed0_2026-01-01_12-00-00"
    bare.mkdir(parents=True)
    write_metrics(bare, 3)
    named = tmp_path / "point_maze@original_dsc_seed4"
    named.mkdir()
    write_metrics(named, 3)
    a, b = P.load_run(bare), P.load_run(named)
    assert (a.task, a.method, a.seed) == ("point_e_maze", "td3", None)
    assert (b.task, b.method, b.seed, b.preset) == ("point_maze", "dsc", 4, "original")


def test_grouping_splits_tasks_and_configs(tmp_path, point_maze, four_rooms):
    root = tmp_path / "outputs"
    for seed in (0, 1):
        make_run(root / f"pm_dsc_{seed}", point_maze, seed=seed, overrides=["+task=point_maze", f"seed={seed}"])
        make_run(root / f"pm_ddpg_{seed}", point_maze, seed=seed, method="ddpg", n_options=0)
    make_run(root / "pm_dsc_eps", point_maze, overrides=["+task=point_maze", "policy_over_options.eps=1000"],
             config={"policy_over_options.eps": 1000, "progress": False, "logger.backend": "wandb"})
    make_run(root / "pm_dsc_threads", point_maze, seed=2, config={"num_threads": 2, "episodes": 300})
    make_run(root / "fr_dsc", four_rooms, overrides=["+task=four_rooms_key"])
    make_run(root / "point_maze@original_dsc_seed0", point_maze)
    groups = P.group_runs(P.find_runs(root))
    got = [(g.task, g.label, sorted(r.name for r in g.runs)) for g in groups]
    assert got == [
        ("four_rooms_key", "dsc", ["fr_dsc"]),
        ("point_maze", "ddpg", ["pm_ddpg_0", "pm_ddpg_1"]),
        ("point_maze", "dsc", ["pm_dsc_0", "pm_dsc_1", "pm_dsc_threads"]),  # threads, episodes: not config
        ("point_maze", "dsc@original", ["point_maze@original_dsc_seed0"]),
        ("point_maze", "dsc[policy_over_options.eps=1000]", ["pm_dsc_eps"]),
    ]
    assert groups[2].legend() == "dsc (3 seeds)" and groups[2].settings == {
        "@preset": None, "policy_over_options.eps": 50_000}
    assert not groups[1].learns_skills and groups[2].learns_skills
    by_method = P.group_runs(P.find_runs(root), by_config=False)
    assert [(g.task, g.label, len(g.runs)) for g in by_method] == [
        ("four_rooms_key", "dsc", 1), ("point_maze", "ddpg", 2), ("point_maze", "dsc", 5)]
    # ignoring a key joins its groups; runs whose configs differ but that set nothing on the command line
    # get every differing key in their names
    assert len(P.group_runs(P.find_runs(root), ["policy_over_options"])) == 4
    a = make_run(tmp_path / "py" / "a", point_maze, config={"agent.tau": 0.001})
    b = make_run(tmp_path / "py" / "b", point_maze, config={"agent.tau": 0.01})
    assert [g.label for g in P.group_runs([P.load_run(a), P.load_run(b)])] == [
        "dsc[agent.tau=0.001]", "dsc[agent.tau=0.01]"]


# ------------------------------------------------------------------------------------------ one run
def test_plot_run_from_files(tmp_path, point_maze):
    run_dir = make_run(tmp_path / "run", point_maze)
    written = P.plot_run(run_dir)
    assert set(written) == set(P.RUN_FIGURES)
    for name in P.RUN_FIGURES:
        assert_png(run_dir / "plots" / f"{name}.png")
        assert not (run_dir / "plots" / f"{name}.svg").exists()
    fig = P.run_figure(run_dir, "learning_curve")
    panels = {ax.get_title().split(",")[0].split("\n")[0]: ax for ax in data_axes(fig)}
    assert set(panels) == {"eval/success", "eval/return", "train/success", "train/return"}
    for key in ("eval/success", "train/success"):
        assert_not_below_zero(panels[key], top=1.05)
    for ax in panels.values():
        assert_integer_episode_ticks(ax)
    assert "last 10 evaluations" in title(fig)
    ax = data_axes(P.run_figure(run_dir, "skills_over_time"))[0]
    assert_not_below_zero(ax)
    assert_integer_episode_ticks(ax)
    with pytest.raises(ValueError, match="unknown run figure"):
        P.plot_run(run_dir, figures=["learning_curves"])


def test_an_unloadable_classifier_leaves_its_panel_out(tmp_path, point_maze):
    run_dir = make_run(tmp_path / "run", point_maze, n_options=2)
    payload = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    del payload["agent"]["options"][2]["state"]["initiation_classifier.kind"]  # as from another version
    save_checkpoint(run_dir / "checkpoint.pt", payload)
    fig = P.run_figure(run_dir, "initiation_sets")
    assert [ax.get_title() for ax in data_axes(fig)] == ["option 1 \u2192 goal"]


def test_flat_and_bare_runs_get_no_skill_figures(tmp_path, point_maze):
    run_dir = make_run(tmp_path / "flat", point_maze, n_options=0, method="ddpg")
    written = P.plot_run(run_dir, prefix="pm_ddpg_")
    assert set(written) == {"trajectories", "learning_curve"}
    assert written["learning_curve"].name == "pm_ddpg_learning_curve.png"
    assert P.run_figure(run_dir, "initiation_sets") is None
    # nothing at all but metrics: no crash, the curve only (and, with svg=True, as SVG too)
    bare = tmp_path / "bare"
    bare.mkdir()
    write_metrics(bare, 4, flat=True)
    assert set(P.plot_run(bare, svg=True)) == {"learning_curve"}
    assert (bare / "plots" / "learning_curve.svg").stat().st_size > 0


def test_plot_run_with_a_live_agent(tmp_path, point_maze):
    run_dir = tmp_path / "live"
    run_dir.mkdir()
    write_metrics(run_dir, 6)
    glob = SimpleNamespace(is_global=True, initiation_classifier=None, index=0)
    learned = SimpleNamespace(is_global=False, index=1, parent_index=-1,
                              initiation_classifier=_classifier(point_maze, (0.0, 8.0)))
    cfg = SimpleNamespace(method="dsc", options=SimpleNamespace(enabled=True), success_window=5)
    agent = SimpleNamespace(option_set=[glob, learned], cfg=cfg)
    written = P.plot_run(run_dir, agent=agent, info=point_maze, svg=False)
    assert set(written) == {"initiation_sets", "learning_curve", "skills_over_time"}  # no eval_trajectories.pt
    assert_png(written["initiation_sets"])
    assert "last 5 evaluations" in title(P.run_figure(run_dir, "learning_curve", agent=agent))


# ------------------------------------------------------------------------------------------ the CLI
def test_plot_cli_on_mixed_runs(tmp_path, point_maze, four_rooms):
    root = tmp_path / "outputs"
    for seed in (0, 1):
        make_run(root / "dsc" / "point_maze" / f"seed{seed}", point_maze, seed=seed)
        make_run(root / "ddpg" / "point_maze" / f"seed{seed}", point_maze, seed=seed, method="ddpg", n_options=0)
    make_run(root / "dsc" / "four_rooms_key" / "seed0", four_rooms, n_options=1, has_key=1.0)
    out = tmp_path / "figs"
    proc = subprocess.run([sys.executable, str(REPO / "recipes" / "plot.py"), str(root), "--out", str(out),
                           "--only", "learning_curve"], capture_output=True, text=True, timeout=180, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    assert "point_maze: ddpg (2 seeds), dsc (2 seeds)" in proc.stdout
    assert "four_rooms_key: dsc (1 seed)" in proc.stdout
    for task in ("point_maze", "four_rooms_key"):
        assert_png(out / f"learning_curves_{task}.png")
        assert_png(out / f"skills_over_time_{task}.png")
    assert_png(out / "dsc" / "point_maze" / "seed0" / "learning_curve.png")
    assert not (out / "dsc" / "point_maze" / "seed0" / "trajectories.png").exists()  # --only
    assert not (out / "learning_curves.png").exists()


def test_plot_cli_ablation(tmp_path, point_maze):
    root = tmp_path / "multirun"
    for job, skills in enumerate((1, 2)):
        make_run(root / f"{job}_seed{job}", point_maze, seed=job, n_options=min(skills, 2),
                 overrides=[f"options.max_skills={skills}", f"seed={job}"], config={"options.max_skills": skills})
    out = tmp_path / "figs"
    proc = subprocess.run(
        [sys.executable, str(REPO / "recipes" / "plot.py"), str(root), "--out", str(out),
         "--ablation", "options.max_skills", "--skip-runs"], capture_output=True, text=True, timeout=120, cwd=REPO,
    )
    assert proc.returncode == 0, proc.stderr
    assert "point_maze: dsc[options.max_skills=1] (1 seed), dsc[options.max_skills=2] (1 seed)" in proc.stdout
    for name in ("learning_curves_point_maze", "skills_over_time_point_maze",
                 "ablation_options_max_skills_point_maze_dsc", "learning_curves_by_options_max_skills_point_maze_dsc"):
        assert_png(out / f"{name}.png")
    assert not (out / "0_seed0").exists()  # --skip-runs
    # train/return = -100 + episode + seed over 12 episodes: mean -93.5 + seed
    assert "| 1 | 1 | -93.500 | -93.500 | -93.500 |" in proc.stdout
    assert "| 2 | 1 | -92.500 | -92.500 | -92.500 |" in proc.stdout
    bad = subprocess.run([sys.executable, str(REPO / "recipes" / "plot.py"), str(tmp_path / "nothing")],
                         capture_output=True, text=True, timeout=60, cwd=REPO)
    assert bad.returncode == 2 and "error:" in bad.stderr


def test_a_run_map_draws_the_goal_tolerance_the_run_trained_with():
    from torchrl_dsc.plotting.per_run import _info_for_run

    run = SimpleNamespace(config={"task": {"name": "reacher", "target_size": 0.01}, "seed": 0}, task="reacher", seed=0)
    assert _info_for_run(run).map.goal_radius == pytest.approx(0.02)
    run.config["task"]["target_size"] = None
    assert _info_for_run(run).map.goal_radius == pytest.approx(0.06)
