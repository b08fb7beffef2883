"""What a learned or hand-written law sees and answers (no rclpy, no
gymnasium): the one definition of the observation shared by the learning
environment (:mod:`.learning`) and the controller node's
``law:=python:module.function``."""

from __future__ import annotations

import math

import numpy as np


def observe(head_xy, yaw: float, waypoints, index: int) -> np.ndarray:
    """The observation of a law (float32, 6): current and next waypoint
    relative to the head (um), cos and sin of the head's direction.  Past
    the last waypoint both relative vectors are zero."""
    w = np.asarray(waypoints, dtype=float).reshape(-1, 2)
    h = np.asarray(head_xy, dtype=float)
    if index < len(w):
        a = (w[index] - h) * 1e6
        b = (w[min(index + 1, len(w) - 1)] - h) * 1e6
    else:
        a = b = np.zeros(2)
    return np.array([a[0], a[1], b[0], b[1], math.cos(yaw), math.sin(yaw)], dtype=np.float32)


def aim_policy(obs) -> float:
    """The simplest law a ``python:`` controller can load: aim the field's
    axis from the head at the current waypoint.  A poor law, on purpose: the
    swimmer turns about its pivot ~39 um ahead of the head, so it ends up
    circling the waypoint, and the raw 25 Hz head samples alias the 8 Hz
    stroke (~±17 um); a good law averages over a period and knows the pivot
    (guidance.py).  It shows the plumbing: env and node give the same run."""
    return math.atan2(float(obs[1]), float(obs[0]))
