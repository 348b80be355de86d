"""The agent's picture of its neighbours: fresh onboard detections plus a table of the
latest radio report of every sender, extrapolated to now and dropped when stale or when
a detection already covers it."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hfgat.wire import RadioReport


@dataclass
class NeighbourTable:
    max_age: float = 2.0
    """radio reports older than this are forgotten, s"""
    merge_radius: float = 3.0
    """a radio report this close to a detection is the same UAV, m"""
    reports: dict[int, RadioReport] = field(default_factory=dict)

    def update(self, radio: tuple[RadioReport, ...]) -> None:
        for r in radio:
            old = self.reports.get(r.sender)
            if old is None or r.t >= old.t:
                self.reports[r.sender] = r

    def neighbours(self, t: float, sensed: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(positions (k, 3), velocities (k, 3), source (k,): 0 sensor, 1 radio) at time t."""
        for s in [s for s, r in self.reports.items() if t - r.t > self.max_age]:
            del self.reports[s]
        sensed = sensed.reshape(-1, 6)
        if self.reports:
            rep = np.array([[*r.pos, *r.vel, t - r.t] for r in self.reports.values()])
            rp = rep[:, :3] + rep[:, 3:6] * rep[:, 6:7]
            if len(sensed):
                d = np.linalg.norm(rp[:, None, :] - sensed[None, :, :3], axis=2).min(axis=1)
                keep = d > self.merge_radius
                rp, rv = rp[keep], rep[keep, 3:6]
            else:
                rv = rep[:, 3:6]
        else:
            rp = rv = np.zeros((0, 3))
        pos = np.vstack([sensed[:, :3], rp])
        vel = np.vstack([sensed[:, 3:6], rv])
        src = np.r_[np.zeros(len(sensed)), np.ones(len(rp))]
        return pos, vel, src
