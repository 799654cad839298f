"""Open contours (an open scan's gaps): their ends stay at their votes."""

from __future__ import annotations

import numpy as np
import pytest

from thicklayer.core.contours import fit_layer
from thicklayer.core.types import Votes


@pytest.mark.parametrize("radius, span_deg, noise", [(20.0, 150.0, 0.05), (30.0, 100.0, 0.1), (15.0, 200.0, 0.05),
                                                     (10.0, 120.0, 0.02)])
def test_open_arc_of_votes_gives_an_open_contour_on_the_arc(radius, span_deg, noise):
    """Votes along an arc (a wall seen up to a gap): open contours that never leave the arc.

    Without the ends held at the data, the end spans of the clamped spline
    ran on past the last votes (1.1 mm off a 20 mm arc) or the swing check
    dropped the contour altogether.
    """
    rng = np.random.default_rng(3)
    n = int(np.radians(span_deg) * radius / 0.3)
    t = np.sort(rng.uniform(0.0, np.radians(span_deg), n))
    r = radius + rng.normal(0.0, noise, n)
    votes = Votes(np.column_stack([r * np.cos(t), r * np.sin(t)]), np.column_stack([-np.sin(t), np.cos(t)]),
                  np.ones(n), np.arange(n))
    contours = fit_layer(votes, separation=1.5, min_feature=1.5, min_weight=3.0, pole_spacing=1.0)
    assert contours and not any(c.closed for c in contours)
    s = np.vstack([c.sample(4000) for c in contours])
    assert np.abs(np.hypot(s[:, 0], s[:, 1]) - radius).max() < 0.4
    ang = np.arctan2(s[:, 1], s[:, 0])
    ang = np.where(ang < -np.pi / 2, ang + 2 * np.pi, ang)
    # and no end runs on past the arc's ends
    assert ang.min() > -np.radians(2.0) and ang.max() < np.radians(span_deg + 2.0)
