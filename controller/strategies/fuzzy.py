"""FVA: Mamdani fuzzy adaptation of the stiffness per axis (paper section 4.A, after its ref. [10]).

Inputs per translational axis i (x, y, z):

* ``E`` = |δ_i|, the tracking error |p_d − p_r| on that axis [m];
* ``F`` = |f_i|, the force magnitude on that axis [N];
* ``C`` = cos θ, the direction of the force relative to the reference velocity (eq. 4),
  one value shared by the axes (the paper's interpretation module computes one cos θ).

Each input has three triangular sets forming a partition of unity (memberships sum to 1):

====  ============================  ===========================  ==========================
set   E [m], r_e = error_range      F [N], r_f = force_range     C (cos θ)
====  ============================  ===========================  ==========================
Low   (−r_e/2, 0, r_e/2)            (−r_f/2, 0, r_f/2)           (−2, −1, 0): opposing
Med   (0, r_e/2, r_e)               (0, r_f/2, r_f)              (−1, 0, 1): across
High  (r_e/2, r_e, ∞) shoulder      (r_f/2, r_f, ∞) shoulder     (0, 1, 2): aligned
====  ============================  ===========================  ==========================

The output, the stiffness K_i [N/m], has triangles Low/Medium/High peaking at k_min, the
midpoint and k_max, each of half-width h = (k_max − k_min)/2, on the universe
[k_min − h, k_max + h]. Because Low and High are symmetric about k_min and k_max, a rule base
that fires only Low (only High) defuzzifies to exactly k_min (k_max), so FVA spans the same
stiffness range as MPVA; the centroid is finally clipped to [k_min, k_max].

Rule base (27 rules, every combination). The force and its direction give an *intent* level I:

==========  ===============  ===============  ===============
F \\ C       Low (opposing)   Med (across)     High (aligned)
==========  ===============  ===============  ===============
Low          Med              Med              Med
Med          High             Med              Low
High         High             Med              Low
==========  ===============  ===============  ===============

(a strong force opposing the motion calls for a stiff arm that holds the track; a strong force
along the motion for a compliant arm that lets the human contribute; a weak force, or one
across the motion, is neutral). The error then shifts the intent: with levels Low = 0,
Med = 1, High = 2, the rule for (E, F, C) concludes ``K is clip(E + I − 1, 0, 2)``:

=========  ====================  ====================  ====================
E \\ I      I Low                 I Med                 I High
=========  ====================  ====================  ====================
Low         K Low                 K Low                 K Med
Med         K Low                 K Med                 K High
High        K Med                 K High                K High
=========  ====================  ====================  ====================

so a high error makes the arm stiffer (paper: "position error High → stiffness increased"),
a strong opposing force sets it High, and a strong aligned force lowers it to Low or Medium
("stiffness reduced to Low or Medium"), also at a high error. The conclusions are
non-decreasing in E, non-decreasing in F when C is opposing, non-increasing in F when C is
aligned, and non-increasing in C; tests/test_fuzzy.py checks that the defuzzified output is
monotone in the same directions. (Max–min inference with centroid defuzzification is not
strictly monotone where clipped output sets overlap: on a dense grid the output ripples back by
at most ≈ 2 N/m, 0.75 % of the default range; the tests allow 1 %.)

Inference: AND = min, OR (aggregation of rules with the same conclusion) = max, implication
= min (clipping of the output set), aggregation of the clipped sets = max, centroid
defuzzification. The damping follows as critical, D = 2√(m K). The output is deliberately
not smoothed: the paper's FVA changes its gains abruptly, which is what MPVA is compared with.

scikit-fuzzy's control API would cost ≈ 1.6 ms per call; this vectorized form (all 27 rules and
3 axes at once over precomputed output memberships) costs a few tens of microseconds.
"""

from __future__ import annotations

import math
import time

import numpy as np

from data.config import DEFAULT_VIRTUAL_MASS, FuzzyParams

from ..vectors import all_finite, clip
from .base import Gains, Observation, Strategy, StrategyStats
from .target import critical_damping

#: Intent level I(F, C), indexed [F level, C level] (0 Low, 1 Medium, 2 High).
INTENT = np.array(
    [
        [1, 1, 1],  # F Low: neutral whatever the direction
        [2, 1, 0],  # F Medium: opposing -> High, across -> Medium, aligned -> Low
        [2, 1, 0],  # F High: same
    ]
)

#: Output level of every rule, indexed [E level, F level, C level].
RULES = np.clip(np.arange(3)[:, None, None] + INTENT[None, :, :] - 1, 0, 2)


def triangles(x: np.ndarray, peak: float | np.ndarray) -> np.ndarray:
    """Memberships of x ≥ 0 in Low/Medium/High triangles peaking at 0, peak/2 and peak
    (High saturates beyond peak; ``peak`` a number, or one per element of x); shape
    x.shape + (3,), rows sum to 1."""
    # With u in [0, 2] each of 1 - u and u - 1 needs one bound only.
    u = clip(np.asarray(x, dtype=float) / (0.5 * peak), 0.0, 2.0)  # 0 .. 2
    low = np.maximum(1.0 - u, 0.0)
    high = np.maximum(u - 1.0, 0.0)
    out = np.empty(u.shape + (3,))
    out[..., 0] = low
    out[..., 1] = 1.0 - low - high
    out[..., 2] = high
    return out


def direction_sets(cos_theta: float) -> np.ndarray:
    """Memberships of cos θ ∈ [−1, 1] in Low (opposing, −1), Medium (across, 0), High
    (aligned, +1); shape (3,), sums to 1."""
    c = min(max(float(cos_theta), -1.0), 1.0)
    return np.array([max(-c, 0.0), 1.0 - abs(c), max(c, 0.0)])


class FuzzyStrategy(Strategy):
    """Fuzzy variable admittance (FVA): stiffness from a Mamdani rule base, damping critical."""

    name = "fva"

    def __init__(self, params: FuzzyParams) -> None:
        super().__init__()
        self.params = params
        k_min, k_max = params.k_min, params.k_max
        half = 0.5 * (k_max - k_min)
        self.universe = np.linspace(k_min - half, k_max + half, params.resolution)
        peaks = np.array([k_min, k_min + half, k_max])
        # Output memberships, shape (3 sets, R samples).
        self.output_sets = np.clip(
            1.0 - np.abs(self.universe[None, :] - peaks[:, None]) / half, 0.0, 1.0
        )
        flat = RULES.reshape(-1)
        # The rules ordered by their conclusion, and where each conclusion's run starts: the OR
        # of the rules with the same conclusion is then one np.maximum.reduceat.
        self._rule_order = np.argsort(flat, kind="stable")
        self._conclusion_starts = np.searchsorted(flat[self._rule_order], np.arange(3))
        mid = np.full(3, k_min + half)
        self._last = Gains(mid, critical_damping(mid, DEFAULT_VIRTUAL_MASS))
        #: The error's then the force's peak per axis: both inputs' sets in one call.
        self._peaks = np.repeat([params.error_range, params.force_range], 3)

    def stiffness(self, deviation: np.ndarray, force: np.ndarray, cos_theta: float) -> np.ndarray:
        """Defuzzified stiffness per axis [N/m] for deviation δ [m], force f [N] and cos θ."""
        mu = triangles(np.abs(np.concatenate((deviation, force))), self._peaks)
        mu_e, mu_f = mu[:3], mu[3:]  # (3 axes, 3 sets) each
        mu_c = direction_sets(cos_theta)  # (3,)
        # Firing strength of every rule (AND = min): (axes, E, F, C) -> (axes, 27).
        fire = np.minimum(
            np.minimum(mu_e[:, :, None, None], mu_f[:, None, :, None]), mu_c[None, None, None, :]
        ).reshape(3, -1)
        # OR of the rules with the same conclusion (max): (axes, 3 output sets).
        level = np.maximum.reduceat(fire[:, self._rule_order], self._conclusion_starts, axis=1)
        # Implication (min, clipping) and aggregation (max) over the output universe.
        agg = np.maximum.reduce(np.minimum(level[:, :, None], self.output_sets[None, :, :]), axis=1)
        area = np.add.reduce(agg, axis=1)
        centroid = (agg @ self.universe) / np.where(area > 0, area, 1.0)
        # The input sets are partitions of unity, so some rule always fires (area > 0); the
        # midpoint is a guard for the impossible case.
        mid = 0.5 * (self.params.k_min + self.params.k_max)
        k = np.where(area > 0, centroid, mid)
        return clip(k, self.params.k_min, self.params.k_max)

    def _gains(self, observation: Observation) -> Gains | None:
        """Gains from the rules, or None when the observation is not finite."""
        dev = np.asarray(observation.deviation, dtype=float)
        force = np.asarray(observation.force, dtype=float)
        cos_theta = float(observation.interpretation.cos_theta)
        mass = float(observation.mass)
        if not (all_finite(dev, force) and math.isfinite(cos_theta + mass) and mass > 0):
            return None
        k = self.stiffness(dev, force, cos_theta)
        return Gains(k, critical_damping(k, mass))

    def reset(self, observation: Observation) -> Gains:
        """Forget counters and return the rule base's gains for the first observation (the
        midpoint stiffness, critically damped, if that observation is not finite)."""
        self.stats = StrategyStats()
        gains = self._gains(observation)
        if gains is None:
            mass = (
                observation.mass
                if np.isfinite(observation.mass) and observation.mass > 0
                else DEFAULT_VIRTUAL_MASS
            )
            k = np.full(3, 0.5 * (self.params.k_min + self.params.k_max))
            gains = Gains(k, critical_damping(k, mass))
        self._last = gains
        return gains

    def update(self, observation: Observation) -> Gains:
        """Stiffness from the rules for this tick, damping critical; no smoothing. A non-finite
        observation keeps the previous gains and counts as a failure."""
        t0 = time.perf_counter()
        gains = self._gains(observation)
        if gains is None:
            self.stats.failures += 1
            gains = self._last
        self._last = gains
        self.stats.updates += 1
        elapsed = time.perf_counter() - t0
        self.stats.last_compute_time = elapsed
        return gains
