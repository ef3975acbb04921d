"""Every numerical tolerance of polyplan, in one place, each with what it is relative to.

No tolerance is absolute: the same map in other units, or moved far from the origin, must
get the same verdict (issue 22). Three kinds:

* **geometric** tolerances are relative to the map's scale (the diagonal of the outer
  boundary's bounding box): :func:`geom_tol` turns one into a length;
* **certificate** tolerances (certify.py, handoff.py) are relative to the magnitude of the
  very terms a row's value is made of, evaluated in the cell's length frame
  (:mod:`polyplan.frame`), with no floor: homogeneous in every unit;
* **solver** tolerances (synthesis/solve.py, synthesis/entry.py, polytope.py) act on
  problems in the cell's nondimensional frame, where lengths, speeds and rates are of order
  one; their ``1 +`` terms therefore mean "one cell diameter", "one characteristic speed".
"""

from __future__ import annotations

#: Relative length below which two points are the same point, a vertex lies on an
#: edge, or a vertex is collinear with its neighbours (distance to the line through
#: them). Multiplied by the map scale.
GEOM_TOL = 1e-9

#: Relative area (fraction of the free-space area) below which an overlap or a gap
#: between cells is considered numerical noise.
AREA_TOL = 1e-9


# ---- certificates (certify.py)

#: A constraint value below ``CERT_TOL * (magnitude of its terms)`` counts as zero, in the
#: cell's nondimensional frame (:mod:`polyplan.frame`): :func:`cert_tol`. No absolute floor.
CERT_TOL = 1e-9
#: Goal cells: distance of the closed-loop equilibrium from the goal, relative to the
#: cell's diameter.
EQUILIBRIUM_TOL = 1e-7
#: Relative imaginary part below which a pole counts as real (a double root computes as a
#: pair with an imaginary part of about sqrt(machine epsilon)).
REAL_POLE_TOL = 1e-6

#: Stored cells (certify.structure_failures): faces, normals and the Lyapunov direction must
#: equal the ones recomputed from the vertices within this (times the largest ``|vertex
#: coordinate|`` for lengths: their round-off; no floor, so that a map in small units is
#: held to the same relative accuracy).
STRUCTURE_TOL = 1e-9

#: The check's own LPs (scipy's HiGHS: the certified set's containment, the handoffs) run
#: with these feasibility tolerances, in the cell's frame (:mod:`polyplan.frame`, lengths
#: of order one): HiGHS's default 1e-7 is looser than the certificate's round-off.
CHECK_LP_OPTIONS = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}

# ---- second-order handoff (handoff.py)

#: A handoff minimum below ``-HANDOFF_TOL * (magnitude of its terms)`` is a failure, in the
#: nondimensional frame of the cell left (:mod:`polyplan.frame`). No absolute floor.
HANDOFF_TOL = 1e-9
#: Handoff design (synthesis/entry.py): a next cell's row (scaled to a unit normal) counts
#: as implied on the leaving states when it is violated by less than
#: ``ENTRY_TOL * (1 + v_max + p1 * diameter)``: round-off only, since carrying a wall that
#: was not needed is always sound.
ENTRY_TOL = 1e-12
#: The relative round-off of a map's own coordinates (a few machine epsilons): a decision
#: of the handoff design's walls within it of a tie, times the coordinates' size over the
#: cell's, is a tie (synthesis/entry.py), so that a map moved far from the origin decides
#: alike.
INPUT_ROUNDOFF = 1e-15

# ---- certified state sets (polytope.py, certify.py, handoff.py; FORMULATION 5b)

#: A certified set whose Chebyshev radius (rows scaled to unit normals) is below
#: ``ENTRY_INTERIOR_TOL * (1 + largest |h_r|)`` has no interior: the certificate refuses it.
ENTRY_INTERIOR_TOL = 1e-9
#: Vertex enumeration: a point is on a row, in the set, or the same as another point within
#: ``VERTEX_TOL * (1 + largest |h_r|)`` (unit rows; Qhull's round-off is about 1e-13).
VERTEX_TOL = 1e-9
#: A simulation start is outside its cell's certified set when its smallest row value is
#: below ``-START_TOL * (p1 * map scale + velocity bound)``, a speed of the map's own
#: (old sets: the smallest ``psi``; certified sets: the smallest ``g_r / |G_r|``).
START_TOL = 1e-9
#: A start position is in a certified set's positions (``EntrySet.velocity_into``) when no row
#: at zero velocity is below ``-VELOCITY_INTO_TOL * (|h_r| + |G_r^x| . |x|)``: round-off of
#: the row's own terms.
VELOCITY_INTO_TOL = 1e-12
#: A row without a rate must be the exit face ``a_e . x <= b_e``: its unit normal and offset
#: must match within ``EXIT_ROW_TOL * (1 + |b_e|)``.
EXIT_ROW_TOL = 1e-9

# ---- exact simulation (simulate.py)

#: Relative accuracy of crossing times (times the current time scale).
TIME_RTOL = 1e-11
#: A face function must drop below ``-FACE_TOL * scale`` to count as crossed (grazing a
#: face within round-off, e.g. leaving through a vertex, is not a crossing).
FACE_TOL = 1e-9
#: The velocity leaves its box when ``b_w - a_w . v`` drops below ``-VELOCITY_TOL * v_max``.
VELOCITY_TOL = 1e-7

# ---- LP and tie-break (synthesis/solve.py)

#: Relative slack on the optimal objective allowed in the tie-break QP.
TIEBREAK_TOL = 1e-10
#: Level of the tie-break's retry when the first QP is infeasible (an LP solver such as CLP
#: whose optimum is below the exact one by up to its feasibility tolerance).
TIEBREAK_RETRY_TOL = 1e-8
#: The tie-break's last attempt (synthesis/solve.py ``_relaxed``): rows that no gains keep
#: exactly, missed by at most this much of ``1 + |bound|`` (round-off of an equality the
#: cell's structure demands, on a map far from the origin), are relaxed by the LP answer's
#: own violation so that the tie-break still picks the gains of least norm. Relative to the
#: row's bound in the cell's frame; the certificate judges the gains as always.
RELAX_TOL = 1e-8
#: A slack above this (relative to the problem's magnitudes) means a constraint fails.
SLACK_TOL = 1e-9
#: A row left out of the tie-break QP's working set joins it when the QP's answer violates
#: it by more than this (relative to ``1 + |its bound|``): the full QP's own accuracy.
WORKING_SET_TOL = 1e-10
#: A tie-break QP that qpOASES cannot initialise is tried again without its entries below
#: this fraction of their row's largest: round-off of exact zeros (a landmark minus the
#: vertex of the certified set at that landmark, some 1e-17), on which its initialisation
#: fails; they move a row by less than this times ``|x|_1`` times the row's largest entry.
ROUNDOFF_TOL = 1e-14

# ---- design radii (synthesis/design.py)

#: Relative excess of an absolute design radius over the cell's largest radius that is
#: still read as equal (round-off of the Charnes-Cooper LP).
RADIUS_TOL = 1e-9

# ---- cutting cells (geometry/split.py)

#: A cut that would cross a face closer than this fraction of the face's length to one of
#: its end points goes through that end point instead (no tiny edges, fewer new vertices).
SNAP_FRACTION = 0.08

# ---- golden-gain regression (regression.py)

#: Stored-gain regression: how far today's objective and gains may be from the golden ones.
OBJECTIVE_RTOL = 1e-7
OBJECTIVE_ATOL = 1e-9
GAIN_ATOL = 1e-6
#: Radii (FORMULATION 4d) come from their own LPs: relative 1e-6.
RADIUS_RTOL = 1e-6


def geom_tol(scale: float) -> float:
    """The absolute length tolerance for a map of the given scale."""
    return GEOM_TOL * max(scale, 1e-300)


def cert_tol(magnitude):
    """The round-off tolerance of a certificate row whose terms have this magnitude (the
    sum of their absolute values, in the cell's frame): relative to the terms alone."""
    return CERT_TOL * magnitude
