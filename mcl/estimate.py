"""The pose the filter reports, and the filter's own honesty check.

- `mode_mean`: the weighted mean of the particles within a radius of a mode (the plain mean of a multi-modal
  posterior lies between its modes).
- `ModeTracker`: the reported estimate follows the mode it has been tracking and moves to another mode only
  after that one has been the heaviest for `switch_s` seconds, so a few frames of look-alikes do not teleport
  the estimate (hysteresis; before any mode holds `established` of the weight, as at a global start, the
  estimate is simply the heaviest mode). A tracked mode that holds less than `lost` of the weight has been left
  by the cloud (a kidnapped robot): the estimate follows the heaviest mode at once.
- `covers`: whether a position lies inside the particle cloud's 95 % highest-density region (a histogram
  over cells: the cells of highest weight that together hold 95 % of it). Over a run, the share of frames
  covered says whether the filter's spread is honest; a filter sure of the wrong place scores low.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _cells(xy: np.ndarray, size: float) -> np.ndarray:
    """(P, 2) -> (P,) int64 cell keys of a square grid of `size` metres."""
    ij = np.floor(xy / size).astype(np.int64)
    return ij[:, 0] * 2_000_003 + ij[:, 1]


def heaviest_cell_centre(xy: np.ndarray, w: np.ndarray, size: float) -> tuple[np.ndarray, float]:
    """The weighted centre (2,) of the heaviest cell of a `size` grid, and that cell's weight."""
    keys = _cells(xy, size)
    uniq, inv = np.unique(keys, return_inverse=True)
    mass = np.bincount(inv, weights=w, minlength=len(uniq))
    k = int(np.argmax(mass))
    sel = inv == k
    return (w[sel] @ xy[sel]) / max(w[sel].sum(), 1e-300), float(mass[k])


def mode_mean(xyz: np.ndarray, yaw: np.ndarray, w: np.ndarray, centre_xy: np.ndarray,
              radius: float) -> tuple[np.ndarray, float, float]:
    """Weighted mean position (3,), circular-mean yaw and total weight of the particles within `radius` (xy) of
    `centre_xy`. With no particle there: (nan, nan, 0)."""
    near = np.linalg.norm(xyz[:, :2] - centre_xy, axis=1) <= radius
    wn = w * near
    mass = float(wn.sum())
    if mass <= 0:
        return np.full(3, np.nan), float("nan"), 0.0
    wn = wn / mass
    return wn @ xyz, float(np.arctan2(wn @ np.sin(yaw), wn @ np.cos(yaw))), mass


def heaviest_mode(xyz: np.ndarray, yaw: np.ndarray, w: np.ndarray, radius: float) -> tuple[np.ndarray, float, float]:
    """The main mode: mean pose and weight of the particles within `radius` of the heaviest cell's centre."""
    centre, _ = heaviest_cell_centre(xyz[:, :2], w, radius)
    return mode_mean(xyz, yaw, w, centre, radius)


@dataclass
class ModeTracker:
    """Hysteresis on the reported mode (module docstring). switch_s = 0: always the heaviest mode."""

    radius_m: float
    switch_s: float = 0.0
    lost: float = 0.0
    established: float = 0.5
    _locked: bool = False
    _since: float | None = None
    lost_switches: int = 0  # times the estimate followed another mode at once because the tracked one was left

    def estimate(self, t: float, xyz: np.ndarray, yaw: np.ndarray, w: np.ndarray,
                 predicted: tuple[np.ndarray, float] | None) -> tuple[np.ndarray, float]:
        """The pose to report at time t from the posterior particles (xyz (P, 3), yaw (P,), weights w (P,)) and
        the previous reported pose carried forward by odometry (`predicted`, None at the first frame)."""
        pos, ang, mass = heaviest_mode(xyz, yaw, w, self.radius_m)
        if self.switch_s <= 0 or predicted is None or not self._locked:
            self._locked = self._locked or mass >= self.established
            self._since = None
            return pos, ang
        p_pos, p_yaw = predicted
        if np.linalg.norm(pos[:2] - p_pos[:2]) <= 2 * self.radius_m:  # the heaviest mode is the tracked one
            self._since = None
            return pos, ang
        if self._since is None:
            self._since = t
        if t - self._since >= self.switch_s:  # another mode has led for long enough: follow it
            self._since = None
            return pos, ang
        local, local_yaw, local_mass = mode_mean(xyz, yaw, w, p_pos[:2], self.radius_m)
        if local_mass < self.lost:  # the cloud has left the tracked mode: nothing to wait for
            self._since = None
            self.lost_switches += 1
            return pos, ang
        return (local, local_yaw) if local_mass > 0 else (p_pos, p_yaw)


def covers(xy: np.ndarray, w: np.ndarray, true_xy: np.ndarray, cell_m: float, mass: float = 0.95) -> bool:
    """Whether `true_xy` lies in the `mass` highest-density region of the weighted particles xy (P, 2)."""
    keys = _cells(xy, cell_m)
    uniq, inv = np.unique(keys, return_inverse=True)
    cm = np.bincount(inv, weights=w, minlength=len(uniq))
    order = np.argsort(-cm, kind="stable")
    cum = np.cumsum(cm[order])
    n_in = int(np.searchsorted(cum, mass * cum[-1], side="left")) + 1
    key = _cells(np.asarray(true_xy, float).reshape(1, 2), cell_m)[0]
    return bool(np.isin(key, uniq[order[:n_in]]))
