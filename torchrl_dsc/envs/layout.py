"""Mazes as text: a grid of wall and free cells, with start, goal, key and lock markers, and a cell size.

A layout is read top row first, and drawn with y pointing up (the text looks like the top-down map)::

    #####
    #G..#        '#' wall      'S' start (one or more)
    ###.#        '.' free      'G' goal  (or 'L', a lock that needs the key 'K')
    #S..#
    #####

Cell ``(row, col)`` (0-based, row 0 at the top) has its centre at ``x = (col - col0) * cell_size`` and
``y = (row0 - row) * cell_size``, where ``(row0, col0)`` is the first start cell in *start order*: bottom row
first, left to right within a row. Start index 0 is therefore always at ``(0, 0)``; the U-maze above has its
start at ``(0, 0)`` and its goal at ``(0, 8)`` with a cell size of 4, as in the original code.

:func:`parse_layout` refuses a malformed layout with a :class:`ValueError` that names the row and column:
ragged rows, unknown characters, a free cell on the edge of the grid (mazes must be enclosed), no start, no
goal or several, a key without a lock or the reverse, and a goal (or key) that some start cannot reach through
free cells (4-connected).
"""

from __future__ import annotations

import math
import textwrap
from collections import deque
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "E_MAZE", "FOUR_ROOMS", "FOUR_ROOMS_LARGE", "LAYOUTS", "U_MAZE", "MazeLayout", "parse_layout", "resolve_layout",
]

WALL, FREE, START, GOAL, KEY, LOCK = "#", ".", "S", "G", "K", "L"
_KNOWN = {WALL: "wall", FREE: "free", START: "start", GOAL: "goal", KEY: "key", LOCK: "lock (goal with key)"}


@dataclass(frozen=True, eq=False)
class MazeLayout:
    """A parsed maze; build one with :func:`parse_layout`.

    Attributes:
        rows: the layout's text rows, top first.
        cell_size: edge length of one square cell, in world units.
        starts: ``[n_starts, 2]`` start cell centres, in start order (bottom row first, left to right).
        goal: ``[2]`` goal (or lock) cell centre.
        key: ``[2]`` key cell centre, or None where the layout has no key.
        needs_key: True when the goal is a lock ('L').
    """

    rows: tuple[str, ...]
    cell_size: float
    starts: np.ndarray
    goal: np.ndarray
    key: np.ndarray | None
    needs_key: bool
    origin: tuple[int, int]  # (row, col) of the cell at (0, 0)
    # set in __post_init__ for the wall test: the walls with a border, 1 / cell_size, the grid's left and top edges
    _grid: list = field(init=False, repr=False)
    _inv_cell: float = field(init=False, repr=False)
    _x_edge: float = field(init=False, repr=False)
    _y_edge: float = field(init=False, repr=False)

    @property
    def shape(self) -> tuple[int, int]:
        return len(self.rows), len(self.rows[0])

    def is_wall(self, row: int, col: int) -> bool:
        """True for wall cells and for anything outside the grid."""
        n_rows, n_cols = self.shape
        return not (0 <= row < n_rows and 0 <= col < n_cols) or self.rows[row][col] == WALL

    def cell_center(self, row: int, col: int) -> tuple[float, float]:
        return (col - self.origin[1]) * self.cell_size, (self.origin[0] - row) * self.cell_size

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        """The ``(row, col)`` of the cell containing the point (cells are closed on the top-left side)."""
        half = 0.5 * self.cell_size
        col = math.floor((x + half) / self.cell_size) + self.origin[1]
        row = self.origin[0] - math.floor((y + half) / self.cell_size)
        return row, col

    @property
    def free_cells(self) -> list[tuple[int, int]]:
        """``(row, col)`` of every non-wall cell, top row first."""
        n_rows, n_cols = self.shape
        return [(r, c) for r in range(n_rows) for c in range(n_cols) if self.rows[r][c] != WALL]

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """``(xmin, xmax, ymin, ymax)`` of the whole grid, walls included."""
        n_rows, n_cols = self.shape
        half = 0.5 * self.cell_size
        x0, y0 = self.cell_center(n_rows - 1, 0)
        x1, y1 = self.cell_center(0, n_cols - 1)
        return x0 - half, x1 + half, y0 - half, y1 + half

    def wall_rects(self) -> np.ndarray:
        """Wall cells merged into few axis-aligned rectangles ``[n, 4]`` as ``(x0, y0, x1, y1)``.

        Runs of wall cells along each row are merged, then runs spanning the same columns in consecutive rows.
        """
        n_rows, n_cols = self.shape
        runs: list[list[int]] = []  # [col0, col1, row0, row1], open while it continues downwards
        open_runs: dict[tuple[int, int], list[int]] = {}
        for r in range(n_rows):
            row_runs, c = [], 0
            while c < n_cols:
                if self.rows[r][c] == WALL:
                    c1 = c
                    while c1 + 1 < n_cols and self.rows[r][c1 + 1] == WALL:
                        c1 += 1
                    row_runs.append((c, c1))
                    c = c1 + 1
                else:
                    c += 1
            next_open = {}
            for span in row_runs:
                run = open_runs.get(span)
                if run is None:
                    run = [span[0], span[1], r, r]
                    runs.append(run)
                run[3] = r
                next_open[span] = run
            open_runs = next_open
        half = 0.5 * self.cell_size
        rects = []
        for c0, c1, r0, r1 in runs:
            xa, ya = self.cell_center(r1, c0)
            xb, yb = self.cell_center(r0, c1)
            rects.append((xa - half, ya - half, xb + half, yb + half))
        return np.asarray(rects, dtype=np.float64).reshape(-1, 4)

    def __post_init__(self) -> None:
        # Hot-path constants for segment_blocked: a padded wall grid (one ring of walls outside the layout).
        n_rows, n_cols = self.shape
        grid = (
            [[True] * (n_cols + 2)]
            + [[True] + [ch == WALL for ch in line] + [True] for line in self.rows]
            + [[True] * (n_cols + 2)]
        )
        half = 0.5 * self.cell_size
        object.__setattr__(self, "_grid", grid)
        object.__setattr__(self, "_inv_cell", 1.0 / self.cell_size)
        object.__setattr__(self, "_x_edge", -self.origin[1] * self.cell_size - half)  # left edge of column 0
        object.__setattr__(self, "_y_edge", self.origin[0] * self.cell_size + half)  # top edge of row 0

    def segment_blocked(self, x0: float, y0: float, x1: float, y1: float, radius: float = 0.0) -> bool:
        """True when the segment from ``(x0, y0)`` to ``(x1, y1)`` touches a wall cell (or leaves the grid).

        Walls are closed squares grown by ``radius`` on every side (square corners: a disk of that radius is
        kept out of every wall, slightly conservatively at corners). Only the cells under the segment's
        bounding box are tested, with an exact slab test, so a move of any length cannot tunnel through a
        wall.
        """
        inv, xe, ye, grid = self._inv_cell, self._x_edge, self._y_edge, self._grid
        if x0 <= x1:
            xlo, xhi = x0 - radius, x1 + radius
        else:
            xlo, xhi = x1 - radius, x0 + radius
        if y0 <= y1:
            ylo, yhi = y0 - radius, y1 + radius
        else:
            ylo, yhi = y1 - radius, y0 + radius
        # Indices into the padded grid (+1). ceil - 1 and floor take in both cells when a bound lies exactly
        # on a cell edge (walls are closed). Anything beyond the layout is clamped onto the ring of padding
        # walls.
        c_lo = math.ceil((xlo - xe) * inv)
        c_hi = math.floor((xhi - xe) * inv) + 1
        r_lo = math.ceil((ye - yhi) * inv)
        r_hi = math.floor((ye - ylo) * inv) + 1
        last_r, last_c = len(grid) - 1, len(grid[0]) - 1
        if c_lo > last_c or r_lo > last_r or c_hi < 0 or r_hi < 0:
            return True  # wholly outside the layout
        if c_lo < 0:
            c_lo = 0
        if r_lo < 0:
            r_lo = 0
        if c_hi > last_c:
            c_hi = last_c
        if r_hi > last_r:
            r_hi = last_r
        if c_lo == c_hi and r_lo == r_hi and not grid[r_lo][c_lo]:
            return False  # within one free cell, which is convex
        cell = self.cell_size
        dx, dy = x1 - x0, y1 - y0
        for r in range(r_lo, r_hi + 1):
            row = grid[r]
            for c in range(c_lo, c_hi + 1):
                if not row[c]:
                    continue
                bx0 = xe + (c - 1) * cell - radius
                by1 = ye - (r - 1) * cell + radius
                if _segment_hits_box(
                    x0, y0, dx, dy, bx0, by1 - cell - 2 * radius, bx0 + cell + 2 * radius, by1
                ):
                    return True
        return False

    def distance_to_wall(self, x: float, y: float) -> float:
        """Chebyshev distance from a point to the nearest wall cell (0 inside), looking 2 cells around."""
        row, col = self.cell_of(x, y)
        half, best = 0.5 * self.cell_size, math.inf
        for r in range(row - 2, row + 3):
            for c in range(col - 2, col + 3):
                if self.is_wall(r, c):
                    cx, cy = self.cell_center(r, c)
                    best = min(best, max(abs(x - cx) - half, abs(y - cy) - half, 0.0))
        return best

    def uniform_free_point(
        self,
        rng: np.random.Generator,
        clearance: float = 0.0,
        avoid: tuple[float, float] | None = None,
        avoid_radius: float = 0.0,
    ) -> tuple[float, float]:
        """A point uniform over the free cells, more than ``clearance`` from every wall (Chebyshev) and more
        than ``avoid_radius`` from ``avoid`` (e.g. the goal), by rejection sampling."""
        cells, half = self.free_cells, 0.5 * self.cell_size
        for _ in range(10_000):
            r, c = cells[int(rng.integers(len(cells)))]
            cx, cy = self.cell_center(r, c)
            x, y = cx + rng.uniform(-half, half), cy + rng.uniform(-half, half)
            if avoid is not None and math.hypot(x - avoid[0], y - avoid[1]) <= avoid_radius:
                continue
            if self.distance_to_wall(x, y) > clearance:
                return x, y
        raise ValueError(f"no free point {clearance} from the walls (and off the goal) in this layout")


def _segment_hits_box(
    x0: float, y0: float, dx: float, dy: float, bx0: float, by0: float, bx1: float, by1: float
) -> bool:
    """Slab test: does ``p + t * d`` for ``t`` in [0, 1] meet the closed box ``[bx0, bx1] x [by0, by1]``?"""
    t_lo, t_hi = 0.0, 1.0
    for p, d, lo, hi in ((x0, dx, bx0, bx1), (y0, dy, by0, by1)):
        if d == 0.0:
            if p < lo or p > hi:
                return False
            continue
        ta, tb = (lo - p) / d, (hi - p) / d
        if ta > tb:
            ta, tb = tb, ta
        t_lo, t_hi = max(t_lo, ta), min(t_hi, tb)
        if t_lo > t_hi:
            return False
    return True


def parse_layout(text: str, cell_size: float) -> MazeLayout:
    """Parse a text maze (see the module docstring) into a :class:`MazeLayout`.

    Leading and trailing blank lines and each line's surrounding whitespace are ignored, so a layout can be an
    indented triple-quoted string.

    Raises:
        ValueError: on a malformed layout; the message names the (0-based) row and column.

    Examples:
        >>> m = parse_layout('''
        ...     #####
        ...     #G..#
        ...     ###.#
        ...     #S..#
        ...     #####''', cell_size=4)
        >>> m.starts.tolist(), m.goal.tolist()
        ([[0.0, 0.0]], [0.0, 8.0])
    """
    if not (isinstance(cell_size, int | float) and cell_size > 0 and math.isfinite(cell_size)):
        raise ValueError(f"maze layout: cell_size must be a positive number, got {cell_size!r}")
    rows = tuple(line.strip() for line in textwrap.dedent(text).strip("\n").splitlines())
    while rows and not rows[0]:
        rows = rows[1:]
    while rows and not rows[-1]:
        rows = rows[:-1]
    if not rows:
        raise ValueError("maze layout is empty")
    width = len(rows[0])
    for r, line in enumerate(rows):
        if len(line) != width:
            col = min(len(line), width)
            raise ValueError(
                f"maze layout: row {r} has {len(line)} cells but row 0 has {width} (ragged rows), "
                f"first difference at row {r}, column {col}"
            )
        for c, ch in enumerate(line):
            if ch not in _KNOWN:
                allowed = ", ".join(f"'{k}' {v}" for k, v in _KNOWN.items())
                raise ValueError(
                    f"maze layout: unknown character {ch!r} at row {r}, column {c}; allowed: {allowed}"
                )
    n_rows = len(rows)
    marks: dict[str, list[tuple[int, int]]] = {m: [] for m in (START, GOAL, KEY, LOCK)}
    for r, line in enumerate(rows):
        for c, ch in enumerate(line):
            if ch in marks:
                marks[ch].append((r, c))
            if ch != WALL and (r in (0, n_rows - 1) or c in (0, width - 1)):
                raise ValueError(
                    f"maze layout: {_KNOWN[ch]} cell at row {r}, column {c} lies on the edge of the grid; "
                    "surround the maze with walls ('#')"
                )
    if not marks[START]:
        raise ValueError("maze layout has no start cell ('S')")
    goals = marks[GOAL] + marks[LOCK]
    if not goals:
        raise ValueError("maze layout has no goal cell ('G', or 'L' for a lock with a key 'K')")
    if len(goals) > 1:
        (r, c) = sorted(goals)[1]
        raise ValueError(f"maze layout: a second goal or lock at row {r}, column {c}; give exactly one")
    if len(marks[KEY]) > 1:
        (r, c) = marks[KEY][1]
        raise ValueError(f"maze layout: a second key at row {r}, column {c}; give at most one")
    if marks[KEY] and not marks[LOCK]:
        (r, c) = marks[KEY][0]
        raise ValueError(f"maze layout: key at row {r}, column {c} but no lock ('L') to use it on")
    if marks[LOCK] and not marks[KEY]:
        (r, c) = marks[LOCK][0]
        raise ValueError(f"maze layout: lock at row {r}, column {c} but no key ('K')")

    # Start order: bottom row first, left to right. The first start is the origin.
    starts = sorted(marks[START], key=lambda rc: (-rc[0], rc[1]))
    targets = [("goal", goals[0])] + [("key", k) for k in marks[KEY]]
    for sr, sc in starts:
        reach = _reachable(rows, (sr, sc))
        for what, (r, c) in targets:
            if (r, c) not in reach:
                raise ValueError(
                    f"maze layout: the {what} at row {r}, column {c} cannot be reached from the start at "
                    f"row {sr}, column {sc}"
                )
    origin = starts[0]
    cell = float(cell_size)

    def center(rc: tuple[int, int]) -> np.ndarray:
        return np.array([(rc[1] - origin[1]) * cell, (origin[0] - rc[0]) * cell], dtype=np.float64)

    return MazeLayout(
        rows=rows,
        cell_size=cell,
        starts=np.stack([center(s) for s in starts]),
        goal=center(goals[0]),
        key=center(marks[KEY][0]) if marks[KEY] else None,
        needs_key=bool(marks[LOCK]),
        origin=origin,
    )


def _reachable(rows: tuple[str, ...], start: tuple[int, int]) -> set[tuple[int, int]]:
    seen, todo = {start}, deque([start])
    while todo:
        r, c = todo.popleft()
        for nr, nc in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
            if (
                (nr, nc) not in seen
                and 0 <= nr < len(rows)
                and 0 <= nc < len(rows[0])
                and rows[nr][nc] != WALL
            ):
                seen.add((nr, nc))
                todo.append((nr, nc))
    return seen


U_MAZE = """
    #####
    #G..#
    ###.#
    #S..#
    #####
"""

# The U-maze with a third rung: starts on the bottom and top rungs, the goal at the end of the middle one.
E_MAZE = """
    #####
    #S..#
    ###.#
    #G..#
    ###.#
    #S..#
    #####
"""

# Four Rooms at the scale of the original code (the default of the ``four_rooms_key`` task): four 3x3-cell rooms
# of cell size 2 in a 9x9 grid, walls one cell thick, one doorway in the middle of each inner wall. Start (0, 0) in
# the bottom-left room, key (8, 8) in the top-right room, lock (0, 8) in the top-left room (paper section 4; the
# top-left room is one doorway from the start, so the lock is near but useless without the key).
# Evidence for the geometry: the author's development code (``maze_env.py``) hard-codes the doorways at world
# (0, 4), (4, 0), (8, 4), (4, 8) around a centre (4, 4), and its ``point2.xml`` puts the key and the lock at
# (8, 8) / (0, 8), the two top rooms: that is this grid at cell size 2 with the start cell at the origin. Start to
# key is 16 units along the corridors' centres, key to lock 8.
FOUR_ROOMS = """
    #########
    #...#...#
    #.L...K.#
    #...#...#
    ##.###.##
    #...#...#
    #.S.....#
    #...#...#
    #########
"""

# A harder exploration benchmark (not the paper's scale): four 4x4-cell rooms joined by four one-cell doorways,
# cell size 3, about 2.2x the original's linear size (start to key 25.5 units straight, about 34 along free
# space). ``task.layout=four_rooms_large`` on the ``four_rooms_key`` task.
FOUR_ROOMS_LARGE = """
    ###########
    #....#....#
    #.L..#..K.#
    #.........#
    #....#....#
    ##.#####.##
    #....#....#
    #....#....#
    #.S.......#
    #....#....#
    ###########
"""

#: Named layouts: ``name -> (text, default cell size)``.
LAYOUTS: dict[str, tuple[str, float]] = {
    "u_maze": (U_MAZE, 4.0),
    "e_maze": (E_MAZE, 4.0),
    "four_rooms": (FOUR_ROOMS, 2.0),
    "four_rooms_large": (FOUR_ROOMS_LARGE, 3.0),
    "ant_u_maze": (U_MAZE, 2.0),  # the author's ant maze: the same U at cell size 2, goal (0, 4)
}


def resolve_layout(layout: str | MazeLayout, cell_size: float | None = None) -> MazeLayout:
    """A :class:`MazeLayout` from a layout name in :data:`LAYOUTS`, a layout text, or a parsed layout.

    ``cell_size`` overrides a named layout's default; it is required for a layout text.
    """
    if isinstance(layout, MazeLayout):
        if cell_size is not None and float(cell_size) != layout.cell_size:
            return parse_layout("\n".join(layout.rows), cell_size)
        return layout
    if not isinstance(layout, str):
        raise ValueError(
            f"layout must be a layout name, a layout text or a MazeLayout, got {type(layout).__name__}"
        )
    if layout in LAYOUTS:
        text, default = LAYOUTS[layout]
        return parse_layout(text, default if cell_size is None else cell_size)
    if "\n" not in layout.strip():
        raise ValueError(f"unknown layout name {layout!r}; known: {sorted(LAYOUTS)} (or pass a layout text)")
    if cell_size is None:
        raise ValueError("a layout text needs a cell_size")
    return parse_layout(layout, cell_size)
