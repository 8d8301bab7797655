"""The boards' plan moves: the few directions in which the frozen-contact model is wrong.

A board stuck under the membrane responds to a vertical move as the frozen-contact
model predicts, but to a horizontal one the machine re-sticks the membrane where it
now touches, and the model carries about 40 % of that response
(``benchmarks/contact_motion.py``, docs/design.md). The machine search
(:mod:`.machine_search`) therefore measures the machine itself along two plan moves
per board, each a rigid motion in the horizontal plane:

* ``offset``: the board shifted across its chord (horizontally, perpendicular to the
  line between its ends), positive away from the frame's centre;
* ``turn``: the board turned about the vertical through its chord's midpoint by the
  angle turn / half (half: half the chord's plan length), so that its ends travel
  the coefficient along their arcs (positive counter-clockwise seen from above).

Coefficients are lengths, m: ``u`` (2 b,) holds per board (offset, turn).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PlanMoves", "plan_moves"]

_UP = np.array([0.0, 1.0, 0.0])


@dataclass(frozen=True)
class PlanMoves:
    """The plan moves of ``b`` boards (:func:`plan_moves`).

    Attributes:
        curves: the b (m_i, 3) centerlines the moves start from, m.
        mids: (b, 3) chord midpoints, m.
        across: (b, 3) unit horizontal directions across each chord, away from the frame's centre.
        half: (b,) half the horizontal chord length, m.
    """

    curves: tuple
    mids: np.ndarray
    across: np.ndarray
    half: np.ndarray

    @property
    def size(self) -> int:
        """The number of coefficients, 2 b."""
        return 2 * len(self.curves)

    def apply(self, u) -> list:
        """The centerlines moved by the coefficients ``u`` (2 b,) m: b (m_i, 3) arrays."""
        u = np.asarray(u, dtype=float)
        if u.shape != (self.size,):
            raise ValueError(f"u must hold (offset, turn) for each of the {len(self.curves)} boards, found shape {u.shape}")
        u = u.reshape(-1, 2)
        out = []
        for c, m, n, h, (off, turn) in zip(self.curves, self.mids, self.across, self.half, u):
            a = turn / h  # rad
            ca, sa = np.cos(a), np.sin(a)
            rot = np.array([[ca, 0.0, sa], [0.0, 1.0, 0.0], [-sa, 0.0, ca]])  # about +y
            out.append((c - m) @ rot.T + m + off * n)
        return out


def plan_moves(curves) -> PlanMoves:
    """The plan moves of the boards with centerlines ``curves`` (b (m_i, 3) arrays, machine frame, m)."""
    curves = tuple(np.asarray(c, dtype=float) for c in curves)
    ends = np.array([[c[0], c[-1]] for c in curves])  # (b, 2, 3)
    mids = ends.mean(axis=1)
    centre = mids.mean(axis=0)
    chord = (ends[:, 1] - ends[:, 0]) * [1.0, 0.0, 1.0]
    half = 0.5 * np.linalg.norm(chord, axis=1)
    if np.any(half <= 0):
        raise ValueError("a board's ends coincide in plan: its plan moves are not defined")
    across = np.cross(chord / (2 * half[:, None]), _UP)
    across *= np.sign(np.einsum("ij,ij->i", across, (mids - centre) * [1.0, 0.0, 1.0]) + 1e-300)[:, None]
    return PlanMoves(curves, mids, across, half)
