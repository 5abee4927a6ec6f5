"""The matcher's tuning: one frozen value, passed down from ``matching``'s public functions to
every solver (``missionplan.planning.rotation``, ``missionplan.planning.transport``).

``DEFAULT_SETTINGS`` is what every plan uses; a caller (a benchmark, a test) passes another
``MatcherSettings`` to ``matching.match_pair`` / ``exact_cost`` / ``match_matrix`` /
``pair_samples`` to try other values. The method each setting belongs to is described in the
``missionplan.planning.matching`` module doc.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from ..errors import InputError


@dataclass(frozen=True)
class MatcherSettings:
    """Every tuning value of the matcher (defaults: what the benches measured best)."""

    #: ``auto`` switches from ``global`` to ``fast`` above this many points (max of n, m).
    auto_fast_above: int = 400
    # Screening grid: directions (and rotation shifts) over the full circle, quantile blocks,
    # the flat stretch of the proxy that also gets starts, and the least gap between starts.
    screen_directions: int = 120
    screen_blocks: int = 24
    screen_plateau: float = 0.03
    screen_gap_rad: float = math.radians(12.0)
    # Starts refined on the coreset, and the finishing passes at full size.
    global_coreset_cells: int = 48
    #: Points per cell below which the clouds are refined at full size (no coreset).
    coreset_min_points: float = 2.5
    #: Starts refined on the coreset (4 missed the best basin of stratified samples, bench_quality).
    global_starts: int = 6
    #: Starts refined at full size when there is no coreset ...
    small_starts: int = 6
    #: ... when one Kabsch step from each is this close to the best.
    small_refine_within: float = 0.02
    #: Distinct coreset optima ranked by an exact solve ...
    global_finish: int = 2
    #: ... when their coreset costs are this close to the best.
    global_rank_within: float = 0.02
    #: fast: finish a second start if its coreset cost is this close.
    global_finish_within: float = 0.02
    distinct_rad: float = math.radians(15.0)
    #: Heading bucket of the coreset duals that warm-start the exact solver.
    guide_bucket_rad: float = math.radians(3.0)
    #: Coreset whose duals warm-start the full-size solves ...
    warm_fine_cells: int = 96
    #: ... from this many points (below: the 48-cell coreset).
    warm_fine_min_points: int = 280
    fast_screen_cells: int = 48
    fast_fine_cells: int = 160
    fast_starts: int = 3
    fast_coreset_rtol: float = 1e-3
    # Convergence: stop when the best angle for the current assignment would lower the cost
    # by less than this fraction.
    refine_rtol: float = 1e-5
    global_rtol: float = 5e-4
    #: global: the full-size refinement of the winning basin ...
    global_finish_rtol: float = 7e-4
    #: ... tries steps this much longer while they turn one way.
    refine_overshoot: float = 2.0
    coreset_rtol: float = 1e-4
    refine_max_iterations: int = 60
    polish_rounds: int = 2
    #: Smaller problems are rugged enough to pay for the polishing probes.
    polish_max_points: int = 120
    polish_step_rad: float = math.radians(1.0)
    exhaustive_step_deg: float = 2.0
    exhaustive_rtol: float = 1e-5
    paper_max_iterations: int = 50
    #: Exact solver: scipy's assignment up to this size (one-to-one, equal weights), else POT.
    lsa_max_points: int = 400
    emd_max_iterations: int = 50_000_000
    #: Pair samples: each of the n = m_j samples is the centroid of this many QoS draws ...
    sample_strata: int = 16
    #: ... fewer when n is large (the draw stays below this many points; at least one per sample).
    sample_strata_max_points: int = 16_000

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.type == "int":
                ok = isinstance(value, int) and not isinstance(value, bool) and value >= 1
                want = "an integer >= 1"
            else:
                ok = (isinstance(value, (int, float)) and not isinstance(value, bool)
                      and math.isfinite(value) and value > 0)
                want = "a finite number > 0"
            if not ok:
                raise InputError(f"matcher settings: {f.name} must be {want}, got {value!r}")


DEFAULT_SETTINGS = MatcherSettings()
