"""Projection of plane points onto a network's track centrelines (nearest tracks).

The centreline polylines are cut into straight pieces of at most ``spacing`` m; a cKDTree
over the piece midpoints gives candidates, then each candidate piece is projected onto
exactly (closest point of a segment). A point's nearest piece has its midpoint within
(distance + spacing/2), so when the k-th nearest midpoint lies further than that the
answer is exact; otherwise the point is redone with a ball query of that radius.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from rail_localization.network.model import NetworkTrack

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


@dataclass(frozen=True)
class NetworkProjection:
    """Closest centreline points: per query point (N,) track index, s (m), distance (m) and
    the closest plane point (N, 2) m."""

    track: IntArray
    s: FloatArray
    distance: FloatArray
    point: FloatArray


@dataclass(frozen=True)
class TrackCandidates:
    """All (point, track) pairs within a radius: per pair the query point index, the track
    index, the s (m) and distance (m) of the closest point of that track."""

    point_index: IntArray
    track: IntArray
    s: FloatArray
    distance: FloatArray


class NetworkProjector:
    """Nearest-track projection over the centrelines of ``tracks`` (plane frame, m)."""

    def __init__(self, tracks: Sequence[NetworkTrack], *, spacing: float = 5.0):
        a, b, s0, s1, k = [], [], [], [], []
        for i, t in enumerate(tracks):
            seg = np.diff(t.xy, axis=0)
            n = np.maximum(1, np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / spacing)).astype(int)
            rep = np.repeat(np.arange(len(seg)), n)
            frac0 = np.concatenate([np.arange(m) / m for m in n])
            frac1 = frac0 + 1.0 / n[rep]
            p0, ds = t.xy[:-1][rep], seg[rep]
            a.append(p0 + frac0[:, None] * ds)
            b.append(p0 + frac1[:, None] * ds)
            sv0, dsv = t.s[:-1][rep], np.diff(t.s)[rep]
            s0.append(sv0 + frac0 * dsv)
            s1.append(sv0 + frac1 * dsv)
            k.append(np.full(len(rep), i))
        self.a = np.vstack(a)
        self.b = np.vstack(b)
        self.s0 = np.concatenate(s0)
        self.s1 = np.concatenate(s1)
        self.piece_track = np.concatenate(k).astype(np.intp)
        self.half = 0.5 * float(np.max(np.hypot(*(self.b - self.a).T)))
        self.tree = cKDTree(0.5 * (self.a + self.b))
        d = self.b - self.a
        self._ax, self._ay = self.a[:, 0].copy(), self.a[:, 1].copy()
        self._dx, self._dy = d[:, 0].copy(), d[:, 1].copy()
        self._inv_dd = 1.0 / np.maximum(self._dx**2 + self._dy**2, 1e-18)
        self._ds = self.s1 - self.s0

    def _onto(self, p: FloatArray, piece: IntArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Exact projection of points p (..., 2) onto pieces (...): distance, s, point."""
        ax, ay = self._ax[piece], self._ay[piece]
        dx, dy = self._dx[piece], self._dy[piece]
        rx, ry = p[..., 0] - ax, p[..., 1] - ay
        u = np.clip((rx * dx + ry * dy) * self._inv_dd[piece], 0.0, 1.0)
        ex, ey = rx - u * dx, ry - u * dy
        dist = np.sqrt(ex * ex + ey * ey)
        s = self.s0[piece] + u * self._ds[piece]
        q = np.stack([ax + u * dx, ay + u * dy], axis=-1)
        return dist, s, q

    def _distance(self, p: FloatArray, piece: IntArray) -> FloatArray:
        """Distance (m) of points p (N, 2) to pieces (N, k)."""
        ax, ay = self._ax[piece], self._ay[piece]
        dx, dy = self._dx[piece], self._dy[piece]
        rx, ry = p[:, 0:1] - ax, p[:, 1:2] - ay
        u = np.clip((rx * dx + ry * dy) * self._inv_dd[piece], 0.0, 1.0)
        ex, ey = rx - u * dx, ry - u * dy
        return np.sqrt(ex * ex + ey * ey)

    def nearest(self, points: ArrayLike, *, k: int = 8) -> NetworkProjection:
        """Closest track point to each plane point (N, 2) m (exact)."""
        p = np.atleast_2d(np.asarray(points, dtype=float))
        n = len(p)
        best_d = np.full(n, np.inf)
        best_piece = np.zeros(n, dtype=np.intp)
        todo = np.arange(n)
        while todo.size:
            kk = min(k, len(self.s0))
            pt = p if todo.size == n else p[todo]
            dk, ik = self.tree.query(pt, k=kk)
            dk = dk.reshape(len(todo), kk)
            ik = ik.reshape(len(todo), kk)
            dist = self._distance(pt, ik)
            j = np.argmin(dist, axis=1)
            rows = np.arange(len(todo))
            best_d[todo] = dist[rows, j]
            best_piece[todo] = ik[rows, j]
            if kk == len(self.s0):
                break
            # exact once no unseen midpoint can be nearer than best + half a piece
            todo = todo[dk[:, -1] - self.half <= best_d[todo]]
            k *= 4
        _, best_s, best_q = self._onto(p, best_piece)
        return NetworkProjection(self.piece_track[best_piece], best_s, best_d, best_q)

    def within(self, points: ArrayLike, radius: float) -> TrackCandidates:
        """For each plane point (N, 2) m, every track passing within ``radius`` m, with the
        closest point of that track (one pair per point and track, sorted by point)."""
        p = np.atleast_2d(np.asarray(points, dtype=float))
        lists = self.tree.query_ball_point(p, radius + self.half, return_sorted=False)
        counts = np.fromiter((len(v) for v in lists), dtype=np.intp, count=len(lists))
        if counts.sum() == 0:
            e = np.zeros(0, dtype=np.intp)
            return TrackCandidates(e, e, np.zeros(0), np.zeros(0))
        pi = np.repeat(np.arange(len(p)), counts)
        piece = np.concatenate([np.asarray(v, dtype=np.intp) for v in lists if len(v)])
        dist, s, _ = self._onto(p[pi], piece)
        trk = self.piece_track[piece]
        keep = dist <= radius
        pi, trk, dist, s = pi[keep], trk[keep], dist[keep], s[keep]
        order = np.lexsort((dist, trk, pi))
        pi, trk, dist, s = pi[order], trk[order], dist[order], s[order]
        first = np.r_[True, (pi[1:] != pi[:-1]) | (trk[1:] != trk[:-1])]
        return TrackCandidates(pi[first], trk[first], s[first], dist[first])
