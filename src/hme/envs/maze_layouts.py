"""Point-maze layouts as data: grids, cell numbering, the cell graph, wall segments and drawing.

The grids are HMEpp's ``env/maze_task.py`` layouts (docs/mazes.md §1.2), printed in the
code's list order: row ``i`` of the list sits at world ``y = (i - i_R) * s`` and column ``j`` at
``x = (j - j_R) * s`` with ``s = CELL_SIZE = 4`` and ``(i_R, j_R)`` the start cell ``R``, so the start
cell centre is the origin. Printed top-down, the grids are therefore upside down relative to the paper's
figures, which draw +y upwards.

Cells are the free squares (``.`` and ``R``), numbered from 1 in row-major order by increasing y (grid
row) then increasing x (grid column): the paper's "annotated from the bottom row upwards" and HMEpp's
``MazeEnv._get_cells_graph`` order. Cell 1 is the start cell. These numbers are the ids used everywhere
(``cell_of``, the cell graph, per-cell metrics ``sr/cell<k>``, heat maps); 0 (``NO_CELL``) means "not in
a free cell" (a wall square or outside the grid).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any

import networkx as nx
import numpy as np

if TYPE_CHECKING:
    from matplotlib.axes import Axes

CELL_SIZE = 4.0
"""Side of a maze square in world units (mujoco-maze ``MAZE_SIZE_SCALING.point``)."""

NO_CELL = 0
"""Cell id returned for a position that is not inside a free cell."""

WALL, FREE, START = "#", ".", "R"

# HMEpp env/maze_task.py (docs/mazes.md §1.2), list order: first line = grid row 0 = the border at y = -4.
GRIDS: dict[str, tuple[str, ...]] = {
    "corridor": (
        "#########",
        "#R.#....#",
        "#..#....#",
        "#.....###",
        "#.......#",
        "###.....#",
        "#....#..#",
        "#....#..#",
        "#########",
    ),
    "four-rooms": (
        "#########",
        "#R..#...#",
        "#.......#",
        "#...#...#",
        "##.###.##",
        "#...#...#",
        "#.......#",
        "#...#...#",
        "#########",
    ),
    "bottleneck": (
        "############",
        "#R..#......#",
        "#......##..#",
        "#...##..####",
        "#####......#",
        "#.....#....#",
        "#.....#....#",
        "#.....#....#",
        "#.....#....#",
        "#.....#....#",
        "#.....#....#",
        "############",
    ),
    "hard": (
        "##################",
        "#R....#..##...##.#",
        "#.###............#",
        "#.#.###.#..#.#...#",
        "#.....#.#.##..####",
        "#.....#.#..#.....#",
        "#.#.#.#.#.##.#..##",
        "##...#####.#..##.#",
        "#..........#.....#",
        "#...##..####..##.#",
        "#.#..#....#....#.#",
        "##...#....#.#.##.#",
        "#..#.#..###.#...##",
        "#.##.#..#...#.#..#",
        "##...#.##.##..####",
        "#..#.#..#..#...#.#",
        "#.##.#########...#",
        "#.#..........#...#",
        "##################",
    ),
    "intermediate": (
        "############",
        "#R.#.#..##.#",
        "#..........#",
        "#.##.##..#.#",
        "#..#.##.##.#",
        "##.####...##",
        "#.....#.#..#",
        "#.##.##.####",
        "###...#..#.#",
        "#...#.##...#",
        "#.##....#..#",
        "############",
    ),
}

MAZE_NAMES: tuple[str, ...] = tuple(GRIDS)
"""Allowed ``maze=`` values, in the order of the reference (Intermediate is probably not in the paper)."""

HMEPP_ENV_IDS: dict[str, str] = {
    "corridor": "PointCorridor-v1",
    "four-rooms": "Point4Rooms-v1",
    "bottleneck": "PointBottleneck-v1",
    "hard": "PointHard-v1",
    "intermediate": "PointIntermediate-v1",
}
"""The authors' gym ids for each maze (docs/mazes.md §0), for cross-referencing logs."""

# mujoco-maze CollisionDetector.NEIGHBORS as (dx, dy): the order segments are created in, which decides
# ties between equally near crossings.
_SEGMENT_NEIGHBOURS: tuple[tuple[int, int], ...] = ((0, -1), (-1, 0), (0, 1), (1, 0))


@dataclass(frozen=True)
class MazeLayout:
    """One maze: its grid and everything derived from it (cells, graph, walls), in world coordinates.

    Args:
        name: the maze's name (one of ``MAZE_NAMES`` for the built-in ones).
        grid: rows of ``#`` (wall), ``.`` (free) and exactly one ``R`` (start, free), in list order:
            row ``i`` is at ``y = (i - i_R) * cell_size``.
        cell_size: side of a square in world units.
    """

    name: str
    grid: tuple[str, ...]
    cell_size: float = CELL_SIZE

    def __post_init__(self) -> None:
        if not self.grid or any(len(row) != len(self.grid[0]) for row in self.grid):
            raise ValueError(f"maze {self.name!r}: grid rows must be non-empty and of equal length")
        bad = set("".join(self.grid)) - {WALL, FREE, START}
        if bad:
            raise ValueError(
                f"maze {self.name!r}: unknown grid characters {sorted(bad)}; expected '#', '.', 'R'"
            )
        starts = sum(row.count(START) for row in self.grid)
        if starts != 1:
            raise ValueError(f"maze {self.name!r}: expected exactly one start cell 'R', found {starts}")
        free = np.array([[ch != WALL for ch in row] for row in self.grid], dtype=bool)
        if free[0].any() or free[-1].any() or free[:, 0].any() or free[:, -1].any():
            raise ValueError(f"maze {self.name!r}: the grid's border must be all wall '#'")
        if self.cell_size <= 0:
            raise ValueError(f"maze {self.name!r}: cell_size must be > 0, got {self.cell_size}")

    # --- grid geometry -------------------------------------------------------------------------------

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, columns) of the grid, border included."""
        return len(self.grid), len(self.grid[0])

    @cached_property
    def free(self) -> np.ndarray:
        """(rows, cols) bool: True where the square is free (``.`` or ``R``)."""
        return np.array([[ch != WALL for ch in row] for row in self.grid], dtype=bool)

    @cached_property
    def start_rowcol(self) -> tuple[int, int]:
        """Grid (row, column) of the start square ``R``."""
        for i, row in enumerate(self.grid):
            if START in row:
                return i, row.index(START)
        raise AssertionError("unreachable: __post_init__ checked there is one start")

    def rowcol_to_xy(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """World (x, y) of square centres, shape ``rows.shape + (2,)``."""
        i0, j0 = self.start_rowcol
        rows, cols = np.asarray(rows), np.asarray(cols)
        return np.stack([(cols - j0) * self.cell_size, (rows - i0) * self.cell_size], axis=-1).astype(float)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(xmin, xmax, ymin, ymax) of the whole grid, border walls included (for plots and bounds)."""
        i0, j0 = self.start_rowcol
        rows, cols = self.shape
        half = self.cell_size / 2
        return (
            -j0 * self.cell_size - half,
            (cols - 1 - j0) * self.cell_size + half,
            -i0 * self.cell_size - half,
            (rows - 1 - i0) * self.cell_size + half,
        )

    # --- cells -----------------------------------------------------------------------------------------

    @cached_property
    def cell_rowcol(self) -> np.ndarray:
        """(N, 2) int grid (row, column) of each cell; row ``k - 1`` is cell ``k`` (row-major, y then x)."""
        rows, cols = np.nonzero(self.free)  # np.nonzero walks row-major: increasing row, then column
        return np.stack([rows, cols], axis=1)

    @property
    def num_cells(self) -> int:
        """Number of free cells (= goals the social partner can propose)."""
        return len(self.cell_rowcol)

    @property
    def cell_ids(self) -> np.ndarray:
        """(N,) int cell ids 1..N."""
        return np.arange(1, self.num_cells + 1)

    @property
    def start_cell(self) -> int:
        """Id of the start cell (always 1: ``R`` is the first free square in row-major order)."""
        return int(self._cell_grid[self.start_rowcol])

    @cached_property
    def centres(self) -> np.ndarray:
        """(N, 2) world centres; row ``k - 1`` is cell ``k``. Index with ``centres[ids - 1]``."""
        c = self.rowcol_to_xy(self.cell_rowcol[:, 0], self.cell_rowcol[:, 1])
        c.setflags(write=False)
        return c

    @cached_property
    def cells(self) -> dict[int, tuple[float, float]]:
        """Cell id -> world (x, y) of its centre."""
        return {k + 1: (float(x), float(y)) for k, (x, y) in enumerate(self.centres)}

    def centre_of(self, cell_ids: int | np.ndarray) -> np.ndarray:
        """World centres of cell ids (any shape), shape ``ids.shape + (2,)``; raises on unknown ids."""
        ids = np.asarray(cell_ids)
        if ids.size and (
            not np.issubdtype(ids.dtype, np.integer) or ids.min() < 1 or ids.max() > self.num_cells
        ):
            raise ValueError(
                f"maze {self.name!r}: cell ids must be integers in 1..{self.num_cells}, got {cell_ids!r}"
            )
        result: np.ndarray = self.centres[ids - 1]
        return result

    @cached_property
    def _cell_grid(self) -> np.ndarray:
        """(rows, cols) int: cell id of each square, ``NO_CELL`` on walls."""
        ids = np.full(self.shape, NO_CELL, dtype=np.int64)
        ids[self.cell_rowcol[:, 0], self.cell_rowcol[:, 1]] = self.cell_ids
        ids.setflags(write=False)
        return ids

    def cell_of(self, xy: np.ndarray) -> np.ndarray:
        """Cell id of each position (the paper's representation φ); ``NO_CELL`` in walls or outside.

        ``xy`` has shape ``(..., 2)``; the result has shape ``xy.shape[:-1]``. The square of a position is
        ``floor((p + s/2) / s)`` squares from the start on each axis, i.e. the nearest centre with ties
        rounded up, exactly HMEpp's ``MazeEnv._get_obs`` ``achieved_cell``.
        """
        xy = np.asarray(xy, dtype=float)
        if xy.shape[-1:] != (2,):
            raise ValueError(f"cell_of expects positions of shape (..., 2), got shape {xy.shape}")
        i0, j0 = self.start_rowcol
        half = self.cell_size / 2
        n_rows, n_cols = self.shape
        with np.errstate(invalid="ignore"):  # NaN positions land on the border: NO_CELL
            cols = np.floor((xy[..., 0] + half) / self.cell_size).astype(np.int64) + j0
            rows = np.floor((xy[..., 1] + half) / self.cell_size).astype(np.int64) + i0
        # Outside the grid clips onto the border, which is all wall (checked at construction): NO_CELL.
        rows = np.minimum(np.maximum(rows, 0), n_rows - 1)
        cols = np.minimum(np.maximum(cols, 0), n_cols - 1)
        return self._cell_grid[rows, cols]

    # --- graph -----------------------------------------------------------------------------------------

    @cached_property
    def cell_graph(self) -> nx.Graph:
        """Frozen undirected graph over cell ids; an edge joins 4-neighbour free cells.

        Node attributes: ``xy`` (centre) and ``rowcol`` (grid square). This is the social partner's
        oracle knowledge (docs/mazes.md §2.1, edges both ways) and the planner's map. Copy it with
        ``nx.Graph(layout.cell_graph)`` (or ``.to_directed()``) to get a mutable graph.
        """
        graph = nx.Graph(name=self.name)
        for k, ((i, j), xy) in enumerate(zip(self.cell_rowcol, self.centres, strict=True), start=1):
            graph.add_node(k, xy=(float(xy[0]), float(xy[1])), rowcol=(int(i), int(j)))
        cell_grid = self._cell_grid
        # East and north neighbours of every cell (the border is all wall, so no bounds checks are needed
        # except the last column/row, which are walls and thus not cells).
        for k, (i, j) in enumerate(self.cell_rowcol, start=1):
            for di, dj in ((0, 1), (1, 0)):
                ni, nj = i + di, j + dj
                if ni < self.shape[0] and nj < self.shape[1] and cell_grid[ni, nj] != NO_CELL:
                    graph.add_edge(k, int(cell_grid[ni, nj]))
        return nx.freeze(graph)

    # --- walls -----------------------------------------------------------------------------------------

    @cached_property
    def wall_rowcol(self) -> np.ndarray:
        """(W, 2) int grid (row, column) of every wall square, row-major."""
        rows, cols = np.nonzero(~self.free)
        return np.stack([rows, cols], axis=1)

    @property
    def wall_centres(self) -> np.ndarray:
        """(W, 2) world centres of the wall squares (the MuJoCo wall boxes)."""
        return self.rowcol_to_xy(self.wall_rowcol[:, 0], self.wall_rowcol[:, 1])

    @functools.cache  # noqa: B019 (layouts are few, immutable and live for the whole process)
    def wall_segments(self, radius: float) -> np.ndarray:
        """(K, 2, 2) collision segments ``[k, endpoint, xy]`` for a point of ``radius``, read-only.

        mujoco-maze ``CollisionDetector``: every wall face next to a free square becomes a segment pushed
        out by ``cell_size / 2 + radius`` from the wall square's centre and as long as the pushed-out square,
        created in the same order (wall squares row-major, then faces in its NEIGHBORS order) so that ties
        between equally near crossings resolve the same way.
        """
        if radius < 0:
            raise ValueError(f"radius must be >= 0, got {radius}")
        offset = self.cell_size / 2 + radius
        segments = []
        n_rows, n_cols = self.shape
        for (i, j), (x, y) in zip(self.wall_rowcol, self.wall_centres, strict=True):
            for dx, dy in _SEGMENT_NEIGHBOURS:
                ni, nj = i + dy, j + dx
                if not (0 <= ni < n_rows and 0 <= nj < n_cols and self.free[ni, nj]):
                    continue
                p1 = (x + offset if dx == 1 else x - offset, y + offset if dy == 1 else y - offset)
                p2 = (x - offset if dx == -1 else x + offset, y - offset if dy == -1 else y + offset)
                segments.append((p1, p2))
        out = np.array(segments, dtype=float).reshape(-1, 2, 2)
        out.setflags(write=False)
        return out

    # --- drawing ---------------------------------------------------------------------------------------

    def draw(
        self,
        ax: Axes,
        values: Sequence[float] | np.ndarray | None = None,
        *,
        cmap: str = "viridis",
        vmin: float = 0.0,
        vmax: float = 1.0,
        label_cells: bool = True,
        fontsize: float = 7.0,
    ) -> dict[str, Any]:
        """Draw the maze on ``ax`` with +y upwards (as the paper's figures): walls grey, cells coloured.

        Args:
            ax: matplotlib axes to draw on.
            values: optional per-cell values (length ``num_cells``, cell ``k`` at index ``k - 1``, NaN for
                "no value") coloured with ``cmap`` between ``vmin`` and ``vmax``: a heat map (e.g. per-cell
                SR). Without it, free cells are drawn light blue.
            label_cells: write each cell's id at its centre (white on dark cells of a heat map, so it stays
                readable).

        Returns:
            ``{"walls": PatchCollection, "cells": PatchCollection, "labels": [Text, ...]}`` so callers can
            add a colour bar (``fig.colorbar(out["cells"], ax=ax)``) or restyle.
        """
        from matplotlib.collections import PatchCollection
        from matplotlib.patches import Rectangle

        half = self.cell_size / 2
        walls = PatchCollection(
            [Rectangle((x - half, y - half), self.cell_size, self.cell_size) for x, y in self.wall_centres],
            facecolor="0.45",
            edgecolor="0.45",
            linewidth=0.5,
        )
        cell_patches = [
            Rectangle((x - half, y - half), self.cell_size, self.cell_size) for x, y in self.centres
        ]
        if values is None:
            cells = PatchCollection(cell_patches, facecolor="#cfe3f7", edgecolor="white", linewidth=0.5)
        else:
            vals = np.asarray(values, dtype=float)
            if vals.shape != (self.num_cells,):
                raise ValueError(
                    f"values must have shape ({self.num_cells},) for maze {self.name!r}, got {vals.shape}"
                )
            cells = PatchCollection(cell_patches, cmap=cmap, edgecolor="white", linewidth=0.5)
            cells.set_array(np.ma.masked_invalid(vals))
            cells.set_clim(vmin, vmax)
        ax.add_collection(walls)
        ax.add_collection(cells)
        labels = []
        if label_cells:
            colours = ["black"] * self.num_cells
            if values is not None:  # white numbers on dark cells (relative luminance below 0.5)
                rgba = cells.to_rgba(np.ma.masked_invalid(vals))
                luminance = rgba[:, :3] @ np.array([0.2126, 0.7152, 0.0722])
                colours = ["white" if lum < 0.5 else "black" for lum in luminance]
            for k, (x, y) in enumerate(self.centres, start=1):
                labels.append(
                    ax.text(x, y, str(k), ha="center", va="center", fontsize=fontsize, color=colours[k - 1])
                )
        xmin, xmax, ymin, ymax = self.extent
        ax.set_xlim(xmin, xmax)
        ax.set_ylim(ymin, ymax)
        ax.set_aspect("equal")
        return {"walls": walls, "cells": cells, "labels": labels}


@functools.cache
def get_layout(name: str) -> MazeLayout:
    """The built-in layout called ``name`` (one of ``MAZE_NAMES``)."""
    if name not in GRIDS:
        raise ValueError(f"unknown maze {name!r}; expected one of {', '.join(MAZE_NAMES)}")
    return MazeLayout(name=name, grid=GRIDS[name])
