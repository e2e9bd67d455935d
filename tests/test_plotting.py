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
from matplotlib.collections import PathCollection, PolyCollection
from matplotlib.patches import Circle

from torchrl_dsc import plotting as P
from torchrl_dsc.checkpoint import save_checkpoint
from torchrl_dsc.envs import task_info
from torchrl_dsc.modules.initiation import InitiationClassifier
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


def write_metrics(run_dir: Path, episodes: int, eval_every: int = 2, options_at=(), seed: int = 0):
    """``train/return = -100 + episode + seed``, evaluations every ``eval_every`` episodes, skills appearing at
    the episodes in ``options_at``."""
    with open(run_dir / "metrics.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=METRICS)
        w.writeheader()
        for e in range(1, episodes + 1):
            evaluated = e % eval_every == 0
            w.writerow({
                "episode": e, "steps": 10 * e, "train/return": -100.0 + e + seed, "train/success": 0.0,
                "train/length": 10, "eval/return": -50.0 + e if evaluated else float("nan"),
                "eval/success": float(e >= 6) if evaluated else float("nan"),
                "options/count": sum(e >= a for a in options_at), "options/pending": 0,
                "policy_over_options/epsilon": 0.1, "time/steps_per_s": 100.0, "time/wall": float(e),
            })


def make_run(run_dir: Path, info, *, n_options: int = 2, episodes: int = 12, seed: int = 0,
             trajectories: bool = True, method: str = "dsc", overrides: list[str] | None = None) -> Path:
    """A run directory as the Trainer writes it, with ``n_options`` fitted classifiers near the goal."""
    run_dir.mkdir(parents=True, exist_ok=True)
    write_metrics(run_dir, episodes, options_at=[3, 7][:n_options], seed=seed)
    goal = np.asarray(info.map.goal, float)
    start = np.asarray(info.map.starts[0], float)
    centres = [goal + (start - goal) * f for f in np.linspace(0.0, 0.8, max(n_options, 1))][:n_options]
    options = [{"parent": -1, "phase": 2, "state": {"positive_states": torch.zeros(0, info.obs_dim)}}]
    for i, c in enumerate(centres):  # option 1 targets the goal (parent -1), option i + 1 targets option i
        pos = _states(info, c, seed=i)
        clf = InitiationClassifier(info.classifier_indices).fit_one_class(pos)
        options.append(_option_entry(clf, -1 if i == 0 else i, pos))
    payload = {
        "task": info.name, "method": method,
        "config": {"task": {"name": info.name, "layout": None, "cell_size": None, "buffer_length": 20},
                   "method": method, "seed": seed, "options": {"max_skills": 0}},
        "agent": {"options": options},
    }
    save_checkpoint(run_dir / "checkpoint.pt", payload)
    summary = {"task": info.name, "method": method, "seed": seed, "episodes": episodes,
               "final_eval_success": 1.0, "best_eval_success": 1.0, "episodes_to_0.8_eval_success": 6,
               "options": n_options, "wall_time_s": 1.0}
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
    assert img[int((8.0 - ymin) / (ymax - ymin) * img.shape[0]), col] == 1
    assert img[int((-5.0 - ymin) / (ymax - ymin) * img.shape[0]), col] == 0
    assert fig.legends, "the figure has a legend"


def test_grid_membership_matches_the_classifier(point_maze):
    one = _classifier(point_maze, (0.0, 8.0))
    two = InitiationClassifier(point_maze.classifier_indices).fit_two_class(
        _states(point_maze, (0.0, 8.0)), _states(point_maze, (8.0, 0.0), seed=3))
    xs, ys = P._grid(point_maze.map.extent, 40)
    gx, gy = np.meshgrid(xs, ys)
    obs = torch.as_tensor(np.tile(point_maze.start_observations[0], (gx.size, 1)))
    obs[:, 0], obs[:, 1] = torch.as_tensor(gx.ravel()), torch.as_tensor(gy.ravel())
    for clf in (one, two):
        inside, decision = P._evaluate_classifier(clf, point_maze, xs, ys, None, None)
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
    key_room = _classifier(four_rooms, (0.0, 18.0), has_key=1.0)
    hall = _classifier(four_rooms, (18.0, 18.0), has_key=0.0, seed=1)
    fig = P.plot_initiation_sets(four_rooms, [key_room, hall], resolution=60, path=tmp_path / "fr.png")
    axes = data_axes(fig)
    assert len(axes) == 4
    rows = sorted({ax.get_subplotspec().rowspan.start for ax in axes})
    assert rows == [0, 1]
    titles = [ax.get_title() for ax in axes]
    assert sum("has_key = 0" in t for t in titles) == 2 and sum("has_key = 1" in t for t in titles) == 2
    assert "Four Rooms" in fig.get_suptitle()
    assert_png(tmp_path / "fr.png")
    # the has_key feature is really set: the key-room option is inside near the lock only with the key
    by_title = {t: ax for t, ax in zip(titles, axes)}
    without, with_key = by_title["option 1\nhas_key = 0"], by_title["option 1\nhas_key = 1"]
    assert with_key.images[0].get_array().sum() > without.images[0].get_array().sum()
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "key" in labels and any("lock" in lab for lab in labels)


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
def test_trajectories_coloured_by_option(tmp_path):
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
    assert "2/2 reached the goal" in ax.get_title()
    assert "Point E-Maze" in fig.get_suptitle()
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels[:3] == ["global option (primitive actions)", "option 1", "option 2"]


def test_trajectories_empty(point_maze):
    fig = P.plot_trajectories(point_maze, [])
    assert any("no test rollouts" in t.get_text() for t in data_axes(fig)[0].texts)


# ------------------------------------------------------------------------------------------ curves
def _rows(values, key="eval/return"):
    return [{"episode": i + 1, key: v} for i, v in enumerate(values)]


def test_learning_curves_median_band_and_nan_skipped(tmp_path):
    nan = float("nan")
    dsc = [_rows([nan, -10.0, nan, -4.0]), _rows([nan, -20.0, nan, -2.0]), _rows([nan, -30.0, nan, 0.0])]
    ddpg = [{"episode": [1, 2, 3, 4], "eval/return": [nan, -40.0, nan, -40.0]}]  # a mapping of columns
    fig = P.plot_learning_curves({"dsc": dsc, "ddpg": ddpg}, task="point_maze", path=tmp_path / "lc.png")
    ax = data_axes(fig)[0]
    assert len(data_axes(fig)) == 1 and len(ax.lines) == 2
    assert list(ax.lines[0].get_xdata()) == [2.0, 4.0]
    assert list(ax.lines[0].get_ydata()) == [-20.0, -2.0]
    assert list(ax.lines[1].get_ydata()) == [-40.0, -40.0]
    bands = [c for c in ax.collections if isinstance(c, PolyCollection)]
    assert len(bands) == 1  # one seed of ddpg: no band
    ys = bands[0].get_paths()[0].vertices[:, 1]
    std2 = float(np.std([-10.0, -20.0, -30.0]))
    assert np.isclose(ys.min(), -20.0 - std2) and np.isclose(ys.max(), -2.0 + float(np.std([-4.0, -2.0, 0.0])))
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["dsc (3 seeds)", "ddpg (1 seed)"]
    assert ax.get_xlabel() == "episode" and "Point-Maze" in fig.get_suptitle()
    assert_png(tmp_path / "lc.png")


def test_learning_curves_several_keys_and_one_run(tmp_path, point_maze):
    run = P.load_run(make_run(tmp_path / "run", point_maze))
    fig = P.plot_learning_curves({"dsc": [run]}, key=("eval/return", "eval/success", "train/return"))
    assert len(data_axes(fig)) == 3
    assert all(len(ax.lines) == 1 for ax in data_axes(fig))
    assert list(data_axes(fig)[0].lines[0].get_xdata()) == [2, 4, 6, 8, 10, 12]
    fig = P.plot_learning_curves({"dsc": [_rows([float("nan")] * 3)]})
    assert any("no eval/return" in t.get_text() for t in data_axes(fig)[0].texts)


def test_skills_over_time_median_over_seeds(tmp_path):
    runs = [_rows([0, 1, 1, 2], "options/count"), _rows([0, 0, 1, 3], "options/count"),
            _rows([0, 2, 2, 4], "options/count")]
    fig = P.plot_skills_over_time(runs, task="four_rooms_key", path=tmp_path / "skills.png")
    ax = data_axes(fig)[0]
    assert len(data_axes(fig)) == 1
    median = [ln for ln in ax.lines if ln.get_label().startswith("median")]
    assert len(median) == 1 and list(median[0].get_ydata()) == [0, 1, 1, 3]
    assert len(ax.lines) == 4  # three seeds and the median
    assert "Four Rooms" in fig.get_suptitle() and ax.get_ylabel().startswith("learned skills")
    assert_png(tmp_path / "skills.png")


def test_ablation_mean_and_std_over_seeds(tmp_path):
    def run(*returns):
        return _rows(list(returns), "train/return")

    groups = {4: [run(-10.0, -6.0), run(-4.0, -4.0)], 1: [run(-20.0, -20.0)], 2: [run(-9.0, -11.0), run(-5.0)]}
    table = P.ablation_table(groups)
    assert [r["value"] for r in table] == [1, 2, 4]
    assert [r["mean"] for r in table] == [-20.0, -7.5, -6.0]
    assert [r["std"] for r in table] == [0.0, 2.5, 2.0]
    assert [r["n"] for r in table] == [1, 2, 2]
    fig = P.plot_ablation(groups, xlabel="options.max_skills", task="point_maze", path=tmp_path / "abl.png")
    ax = data_axes(fig)[0]
    assert len(data_axes(fig)) == 1
    assert list(ax.lines[0].get_xdata()) == [1.0, 2.0, 4.0]
    assert list(ax.lines[0].get_ydata()) == [-20.0, -7.5, -6.0]
    assert ax.get_xlabel() == "options.max_skills"
    assert_png(tmp_path / "abl.png")
    fig = P.plot_ablation({"a": [run(1.0)], "b": [run(3.0)]}, xlabel="variant")  # categories
    assert [t.get_text() for t in data_axes(fig)[0].get_xticklabels()] == ["a", "b"]


# ------------------------------------------------------------------------------------------ runs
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
    eval_return = runs[0].column("eval/return")
    assert math.isnan(eval_return[0]) and eval_return[1] == -48.0
    assert P.find_runs(root / "1_seed1")[0].name == "1_seed1"


def test_plot_run_from_files(tmp_path, point_maze):
    run_dir = make_run(tmp_path / "run", point_maze)
    written = P.plot_run(run_dir)
    names = {"initiation_sets", "trajectories", "learning_curve", "skills_over_time"}
    assert set(written) == names
    for name in names:
        assert_png(run_dir / "plots" / f"{name}.png")
        assert not (run_dir / "plots" / f"{name}.svg").exists()


def test_plot_run_zero_options_no_trajectories(tmp_path, point_maze):
    run_dir = make_run(tmp_path / "flat", point_maze, n_options=0, trajectories=False, method="ddpg")
    written = P.plot_run(run_dir)
    assert set(written) == {"initiation_sets", "trajectories", "learning_curve", "skills_over_time"}
    assert_png(written["initiation_sets"])
    # nothing at all but metrics: no crash, the curves only (and, with svg=True, as SVG too)
    bare = tmp_path / "bare"
    bare.mkdir()
    write_metrics(bare, 4)
    assert set(P.plot_run(bare, svg=True)) == {"learning_curve", "skills_over_time"}
    assert (bare / "plots" / "learning_curve.svg").stat().st_size > 0


def test_plot_run_with_a_live_agent(tmp_path, point_maze):
    run_dir = tmp_path / "live"
    run_dir.mkdir()
    write_metrics(run_dir, 6)
    glob = SimpleNamespace(is_global=True, initiation_classifier=None, index=0)
    learned = SimpleNamespace(is_global=False, index=1, parent_index=-1,
                              initiation_classifier=_classifier(point_maze, (0.0, 8.0)))
    agent = SimpleNamespace(option_set=[glob, learned], cfg=SimpleNamespace(method="dsc"))
    written = P.plot_run(run_dir, agent=agent, info=point_maze, svg=False)
    assert set(written) == {"initiation_sets", "trajectories", "learning_curve", "skills_over_time"}
    assert_png(written["initiation_sets"])


# ------------------------------------------------------------------------------------------ the CLI
def test_plot_cli_on_a_multirun(tmp_path, point_maze):
    root = tmp_path / "multirun"
    for job, skills in enumerate((1, 2)):
        make_run(root / f"{job}_seed{job}", point_maze, seed=job, n_options=min(skills, 2),
                 overrides=[f"options.max_skills={skills}", f"seed={job}"])
    out = tmp_path / "figs"
    proc = subprocess.run(
        [sys.executable, str(REPO / "recipes" / "plot.py"), str(root), "--out", str(out),
         "--ablation", "options.max_skills"], capture_output=True, text=True, timeout=120, cwd=REPO,
    )
    assert proc.returncode == 0, proc.stderr
    for job in range(2):
        for name in ("initiation_sets", "trajectories", "learning_curve", "skills_over_time"):
            assert_png(out / f"{job}_seed{job}" / f"{name}.png")
            assert not (out / f"{job}_seed{job}" / f"{name}.svg").exists()  # --svg not given
    for name in ("learning_curves", "skills_over_time", "ablation_options_max_skills",
                 "learning_curves_by_options_max_skills"):
        assert_png(out / f"{name}.png")
    # train/return = -100 + episode + seed over 12 episodes: mean -93.5 + seed
    assert "| 1 | 1 | -93.500 | 0.000 |" in proc.stdout
    assert "| 2 | 1 | -92.500 | 0.000 |" in proc.stdout
    bad = subprocess.run([sys.executable, str(REPO / "recipes" / "plot.py"), str(tmp_path / "nothing")],
                         capture_output=True, text=True, timeout=60, cwd=REPO)
    assert bad.returncode == 2 and "error:" in bad.stderr
