"""Wall collision of the point mazes: mujoco-maze's segment-vs-wall rule, vectorised over a batch of moves.

Shared by both backends (``hme.envs.maze_physics``): walls are never MuJoCo contacts, even in the
original, so this one rule decides every wall hit.
"""

from __future__ import annotations

import numpy as np

from hme.envs.maze_layouts import NO_CELL, MazeLayout

COLLISION_RADIUS = 0.4
"""mujoco-maze ``PointEnv.RADIUS``: collision segments are pushed this far out of the wall squares."""

RESTITUTION = 0.8
"""mujoco-maze ``MazeEnv`` ``restitution_coef``: fraction of the reflected overshoot kept after a hit."""

MIN_MOVE = 1e-8
"""mujoco-maze ``CollisionDetector.detect``: moves no longer than this never collide."""

__all__ = ["COLLISION_RADIUS", "MIN_MOVE", "RESTITUTION", "WallCollider"]


class WallCollider:
    """mujoco-maze's manual collision, vectorised over a batch of moves.

    For a move ``old → new`` that crosses collision segments, the nearest crossing ``p`` (first segment
    on ties) is taken and the point goes to ``p + restitution · (reflect(new) − p)``, the reflection being
    across that segment's line; if the move ``old → that position`` crosses a segment again, the point
    stays at ``old``. Crossing tests count touching (``≤ 0``), as ``Line._intersect`` does.

    Speed, with the result unchanged: a move with both ends strictly inside its cell's *clear box* (a box
    around the cell that no segment enters) crosses nothing and is not tested at all. Any other move of
    length ≤ ``reach`` from a point in cell ``c`` can only cross the few segments within ``reach`` of
    ``c``'s square (at most 8 in the built-in mazes, against up to 284 in all), so it is tested against
    its cell's candidate list, padded with a far-away segment that never crosses. Longer moves (MuJoCo
    drift beyond ``reach``) and points outside every cell are tested against all segments. Candidates keep
    the global segment order, so ties resolve exactly as with the full list.
    """

    def __init__(
        self,
        layout: MazeLayout,
        radius: float = COLLISION_RADIUS,
        restitution: float = RESTITUTION,
        reach: float = 2.0,
    ) -> None:
        self.layout = layout
        self.segments = layout.wall_segments(radius)
        self.restitution, self.reach = float(restitution), float(reach)
        never = np.array([[[1e9, 1e9], [1e9 + 1.0, 1e9]]])  # crossed by no move inside the maze
        seg = np.concatenate([self.segments, never])  # (K + 1, 2, 2); index K = padding
        p1, p2 = seg[:, 0], seg[:, 1]
        v1 = p2 - p1
        # per segment: p1x, p1y, p2x, p2y, v1x, v1y
        self._params = np.concatenate([p1, p2, v1], axis=1)  # (K + 1, 6)
        self._p1, self._v1, self._v1_sq = p1, v1, np.sum(v1**2, axis=1)
        lo, hi = seg.min(axis=1), seg.max(axis=1)
        reach_box = layout.cell_size / 2 + self.reach
        lists: list[list[int] | np.ndarray] = [[]]  # NO_CELL row: unused (full test)
        for c in layout.centres:
            near = np.all((hi[:-1] >= c - reach_box) & (lo[:-1] <= c + reach_box), axis=1)
            lists.append(np.flatnonzero(near))
        width = max(1, max(len(ids) for ids in lists))
        table = np.full((layout.num_cells + 1, width), len(seg) - 1, dtype=np.int64)
        for c, ids in enumerate(lists):
            table[c, : len(ids)] = ids
        # gathered per move as one (B, 6, width) block: p1x, p1y, p2x, p2y, v1x, v1y
        self._candidate_params = np.ascontiguousarray(np.swapaxes(self._params[table], 1, 2))
        self._all_params = self._params[:-1].T[None]  # (1, 6, K)
        self._candidates = table
        self._clear_boxes = self._clear_boxes_per_cell(lo[:-1], hi[:-1])

    def _clear_boxes_per_cell(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """(N + 1, 4) boxes ``(xmin, ymin, xmax, ymax)`` around each cell with no segment inside them.

        A move with both ends strictly inside its cell's box crosses nothing (the box is convex), so it
        needs no segment test. Each box starts as the cell square grown by ``reach`` and is cut back to
        every segment that still enters it, nearest first (segment lines are at least ``s/2 - radius``
        from a cell centre, so the centre stays inside). Row ``NO_CELL`` is empty: always tested.
        """
        boxes = np.empty((self.layout.num_cells + 1, 4))
        boxes[NO_CELL] = (np.inf, np.inf, -np.inf, -np.inf)
        grow = self.layout.cell_size / 2 + self.reach
        for cell, centre in enumerate(self.layout.centres, start=1):
            box_lo, box_hi = centre - grow, centre + grow
            axis = np.where(lo[:, 0] == hi[:, 0], 0, 1)  # the coordinate each segment's line fixes
            offset = np.abs(lo[np.arange(len(lo)), axis] - centre[axis])
            for k in np.argsort(offset, kind="stable"):
                a, other = axis[k], 1 - axis[k]
                line = lo[k, a]
                if not (box_lo[a] < line < box_hi[a]):
                    continue
                if max(lo[k, other], box_lo[other]) >= min(hi[k, other], box_hi[other]):
                    continue  # the segment misses the box (or only touches its boundary)
                if line > centre[a]:
                    box_hi[a] = line
                else:
                    box_lo[a] = line
            boxes[cell] = (*box_lo, *box_hi)
        return boxes

    def _needs_test(self, old: np.ndarray, new: np.ndarray, old_cells: np.ndarray) -> np.ndarray:
        """Rows whose move is not inside its cell's clear box (the only ones that can cross a segment)."""
        box = self._clear_boxes[old_cells]
        lo, hi = box[:, :2], box[:, 2:]
        inside = (old > lo) & (old < hi) & (new > lo) & (new < hi)
        return np.flatnonzero(~inside.all(axis=1))

    @staticmethod
    def _nearest(old: np.ndarray, new: np.ndarray, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Index (into the last axis of ``params``, (B or 1, 6, M)) and ``t`` of the nearest crossing."""
        p1x, p1y, p2x, p2y, v1x, v1y = (params[:, i] for i in range(6))
        ax, ay = old[:, 0:1], old[:, 1:2]
        bx, by = new[:, 0:1], new[:, 1:2]
        v2x, v2y = bx - ax, by - ay
        c_old = v1x * (ay - p1y) - v1y * (ax - p1x)  # cross(v1, old - p1)
        c_new = v1x * (by - p1y) - v1y * (bx - p1x)  # cross(v1, new - p1)
        d_p1 = v2x * (p1y - ay) - v2y * (p1x - ax)  # cross(v2, p1 - old)
        d_p2 = v2x * (p2y - ay) - v2y * (p2x - ax)  # cross(v2, p2 - old)
        denom = c_old - c_new  # = cross(v2, v1); 0 for parallel moves
        hit = (c_old * c_new <= 0.0) & (d_p1 * d_p2 <= 0.0) & (denom != 0.0)
        hit &= (v2x * v2x + v2y * v2y) > MIN_MOVE**2
        t = np.divide(c_old, denom, out=np.full(hit.shape, np.inf), where=hit)
        nearest = np.argmin(t, axis=1)  # first index on ties, as the reference's strict <
        return nearest, t[np.arange(len(t)), nearest]

    def crossings(
        self, old: np.ndarray, new: np.ndarray, old_cells: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """For moves ``(B, 2) → (B, 2)``: the nearest crossed segment and where along the move.

        Returns ``(segment, t)``: ``segment`` (B,) int index into ``segments``, -1 where nothing is
        crossed; ``t`` (B,), the crossing point being ``old + t · (new − old)`` (inf where none).
        ``old_cells`` (the cell ids of ``old``) saves a ``cell_of`` when the caller has them.
        """
        if old_cells is None:
            old_cells = self.layout.cell_of(old)
        segment = np.full(len(old), -1, dtype=np.int64)
        t = np.full(len(old), np.inf)
        rows = self._needs_test(old, new, old_cells)
        if rows.size == 0:
            return segment, t
        o, n, cells = old[rows], new[rows], old_cells[rows]
        nearest, t_rows = self._nearest(o, n, self._candidate_params[cells])
        seg_rows = self._candidates[cells, nearest]
        d = n - o
        far = np.flatnonzero((d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] > self.reach**2) | (cells == NO_CELL))
        if far.size:
            seg_rows[far], t_rows[far] = self._nearest(o[far], n[far], self._all_params)
        seg_rows[t_rows == np.inf] = -1
        segment[rows], t[rows] = seg_rows, t_rows
        return segment, t

    def resolve(self, old: np.ndarray, new: np.ndarray, old_cells: np.ndarray | None = None) -> np.ndarray:
        """Positions (B, 2) after the collision rule for moves ``old → new`` (rows without a hit: ``new``)."""
        if old_cells is None:
            old_cells = self.layout.cell_of(old)
        segment, t = self.crossings(old, new, old_cells)
        rows = np.flatnonzero(segment >= 0)
        if rows.size == 0:
            return new
        out = new.copy()
        o, n, k = old[rows], new[rows], segment[rows]
        point = o + t[rows, None] * (n - o)
        p1, v1 = self._p1[k], self._v1[k]
        projection = p1 + v1 * (np.sum((n - p1) * v1, axis=1) / self._v1_sq[k])[:, None]
        reflection = 2.0 * projection - n
        bounced = point + self.restitution * (reflection - point)
        again, _ = self.crossings(o, bounced, old_cells[rows])
        out[rows] = np.where((again >= 0)[:, None], o, bounced)
        return out
