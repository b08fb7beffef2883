"""The straight swimmer as one rigid body: its resistance, and the point it
turns about (the pivot the guidance steers).  Above the chain model (it
builds one), below everything that needs a pivot."""

from __future__ import annotations

import numpy as np

from .chain import ChainModel
from .forces import Drag, body_resistance
from .params import SwimmerParams

__all__ = ["rigid_resistance", "pivot_offset"]


def rigid_resistance(params: SwimmerParams, drag: Drag | None = None):
    """The straight swimmer as one rigid body: its 3x3 body-frame resistance
    about the head's free end x_1 (SI), by the same quadrature."""
    rigid = params.replace(kappa=np.full(params.n_segments - 1, np.inf)) \
        if params.n_segments > 1 else params
    m = ChainModel(rigid, drag=drag)
    return body_resistance(m, m.drag)[0]


def pivot_offset(params: SwimmerParams, drag=None) -> float:
    """Distance (m) from the head's centre to the straight swimmer's centre of
    rotation, along the body: where a pure torque turns it.  A rigid rotation
    about x_1 + c e is force-free where the straight body's resistance about
    x_1 (rigid_resistance, from the drag law; RFT by default) gives
    zero normal force: c = D_nw / D_nn (for RFT the first moment of the
    normal drag over its total, eqs. 3-4); minus l_head / 2 from the head's
    centre."""
    D = rigid_resistance(params, drag)
    return float(D[1, 2] / D[1, 1]) - float(params.lengths[0]) / 2
