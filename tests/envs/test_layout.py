"""Text layouts: coordinates, wall geometry, the path test, and refusal of malformed layouts."""

import numpy as np
import pytest

from torchrl_dsc.envs.layout import LAYOUTS, parse_layout, resolve_layout


def _in_rects(x, y, rects):
    return any(x0 <= x <= x1 and y0 <= y <= y1 for x0, y0, x1, y1 in rects)


def test_u_maze_matches_the_original_geometry():
    m = resolve_layout("u_maze")
    assert m.cell_size == 4
    assert m.starts.tolist() == [[0.0, 0.0]] and m.goal.tolist() == [0.0, 8.0] and m.key is None
    centres = sorted(m.cell_center(r, c) for r, c in m.free_cells)
    assert centres == sorted([(0, 0), (4, 0), (8, 0), (8, 4), (8, 8), (4, 8), (0, 8)])
    rects = m.wall_rects()
    # inner wall spans x in [-2, 6], y in [2, 6]; the outer walls bound the free space [-2, 10]^2
    for x, y in [(-1.9, 2.1), (5.9, 5.9), (0, 4)]:
        assert _in_rects(x, y, rects)
    for x, y in [(6.1, 4), (8, 4), (-1.9, 1.9), (-1.9, 6.1), (9.9, 9.9)]:
        assert not _in_rects(x, y, rects)
    for x, y in [(-2.1, 0), (10.1, 5), (5, 10.1), (5, -2.1)]:
        assert _in_rects(x, y, rects)
    assert m.extent == (-6.0, 14.0, -6.0, 14.0)


def test_e_maze_and_four_rooms_and_ant_layouts():
    e = resolve_layout("e_maze")
    assert e.starts.tolist() == [[0.0, 0.0], [0.0, 16.0]] and e.goal.tolist() == [0.0, 8.0]
    f = resolve_layout("four_rooms")
    # the original code's geometry: doorways at (0, 4), (4, 0), (8, 4), (4, 8) around the centre (4, 4), key and
    # lock at (8, 8) / (0, 8) (top-right and top-left rooms), start at the origin in the bottom-left room
    assert f.cell_size == 2 and f.needs_key and f.shape == (9, 9)
    assert f.starts.tolist() == [[0.0, 0.0]] and f.key.tolist() == [8.0, 8.0] and f.goal.tolist() == [0.0, 8.0]
    rc, cc = f.cell_of(4.0, 4.0)
    assert f.is_wall(rc, cc)
    doors = sorted(f.cell_center(r, c) for r, c in f.free_cells if r == rc or c == cc)
    assert doors == [(0.0, 4.0), (4.0, 0.0), (4.0, 8.0), (8.0, 4.0)]
    large = resolve_layout("four_rooms_large")
    assert large.cell_size == 3 and large.needs_key and large.shape == (11, 11)
    start, key, lock = large.starts[0], large.key, large.goal
    # rooms are the quadrants around the centre cell (9, 9): start bottom-left, key top-right, lock top-left
    cx, cy = 9.0, 9.0
    assert start[0] < cx and start[1] < cy
    assert key[0] > cx and key[1] > cy
    assert lock[0] < cx and lock[1] > cy
    rc, cc = large.cell_of(cx, cy)
    assert len([(r, c) for r, c in large.free_cells if r == rc or c == cc]) == 4
    a = resolve_layout("ant_u_maze")
    assert a.cell_size == 2 and a.goal.tolist() == [0.0, 4.0] and a.rows == resolve_layout("u_maze").rows


@pytest.mark.parametrize("name", sorted(LAYOUTS))
def test_wall_rects_cover_exactly_the_wall_cells(name):
    m = resolve_layout(name)
    rects = m.wall_rects()
    n_rows, n_cols = m.shape
    half = m.cell_size / 2
    for r in range(n_rows):
        for c in range(n_cols):
            x, y = m.cell_center(r, c)
            for dx, dy in [(0, 0), (0.9 * half, 0.9 * half), (-0.9 * half, 0.3 * half)]:
                assert _in_rects(x + dx, y + dy, rects) == m.is_wall(r, c), (r, c)
            assert m.cell_of(x, y) == (r, c)


def _inside_any(points, rects):
    """``[n]`` bool: which of the ``[n, 2]`` points lie in some closed rectangle."""
    x, y = points[:, :1], points[:, 1:]
    return ((rects[:, 0] <= x) & (x <= rects[:, 2]) & (rects[:, 1] <= y) & (y <= rects[:, 3])).any(axis=1)


@pytest.mark.parametrize("name", sorted(LAYOUTS))
def test_segment_test_agrees_with_dense_sampling(name):
    m = resolve_layout(name)
    rects = m.wall_rects()
    xmin, xmax, ymin, ymax = m.extent
    rng = np.random.default_rng(0)
    ts = np.linspace(0, 1, 400)[:, None]
    hits = 0
    for _ in range(1500):
        p0 = rng.uniform([xmin + m.cell_size, ymin + m.cell_size], [xmax - m.cell_size, ymax - m.cell_size])
        p1 = p0 + rng.uniform(-2, 2, size=2)
        points = p0 + ts * (p1 - p0)
        sampled = _inside_any(points, rects).any()
        blocked = m.segment_blocked(*p0, *p1)
        hits += blocked
        if sampled:
            assert blocked  # sampling can miss a grazing touch, never invent one
        elif blocked:  # a touch the samples missed is a graze: within one sample gap of a wall
            gap = np.linalg.norm(p1 - p0) / 399
            near = [_inside_any(points + d, rects).any() for d in ([gap, 0], [-gap, 0], [0, gap], [0, -gap])]
            assert any(near)
    assert hits > 100


def test_radius_keeps_the_agent_away_from_walls():
    m = resolve_layout("u_maze")
    assert not m.segment_blocked(0, 0, 1.5, 1.5)
    assert m.segment_blocked(0, 0, 1.5, 1.5, radius=0.6)  # inner wall starts at y = 2
    assert m.segment_blocked(0, 0, 0, 2.0) and not m.segment_blocked(0, 0, 0, 1.99)


_GOOD = ["#####", "#G..#", "###.#", "#S..#", "#####"]


def _with(row, col, ch, rows=_GOOD):
    rows = list(rows)
    rows[row] = rows[row][:col] + ch + rows[row][col + 1 :]
    return "\n".join(rows)


@pytest.mark.parametrize(
    "text, pattern",
    [
        (_with(3, 1, "."), "no start"),
        (_with(1, 1, "."), "no goal"),
        (_with(2, 3, "#"), r"goal at row 1, column 1 cannot be reached from the start at row 3, column 1"),
        ("\n".join(_GOOD[:2] + ["###.##"] + _GOOD[3:]), r"row 2 .*ragged.*row 2, column 5"),
        (_with(1, 2, "x"), r"unknown character 'x' at row 1, column 2"),
        (_with(0, 2, "."), r"row 0, column 2 lies on the edge"),
        (_with(1, 3, "G"), r"second goal or lock at row 1, column 3"),
        (_with(1, 3, "K"), r"key at row 1, column 3 but no lock"),
        (_with(1, 1, "L"), r"lock at row 1, column 1 but no key"),
        ("", "empty"),
    ],
)
def test_malformed_layouts_are_refused_with_row_and_column(text, pattern):
    with pytest.raises(ValueError, match=pattern):
        parse_layout(text, cell_size=4)


def test_unreachable_key_and_bad_cell_size():
    text = "\n".join(["#######", "#S..#K#", "#L..###", "#######"])
    with pytest.raises(ValueError, match=r"key at row 1, column 5 cannot be reached"):
        parse_layout(text, 3)
    with pytest.raises(ValueError, match="cell_size"):
        parse_layout("\n".join(_GOOD), 0)
    with pytest.raises(ValueError, match="unknown layout name"):
        resolve_layout("no_such_maze")
    with pytest.raises(ValueError, match="needs a cell_size"):
        resolve_layout("\n".join(_GOOD))


def test_a_new_maze_is_a_few_lines():
    m = parse_layout(
        """
        ######
        #S..G#
        ######
        """,
        cell_size=2,
    )
    assert m.starts.tolist() == [[0.0, 0.0]] and m.goal.tolist() == [6.0, 0.0]
