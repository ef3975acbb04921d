"""What a robot model is: the :class:`Model` base class (FORMULATION 4a, 4b, 6, 7).

polyplan's robots move in the plane, so every model's state ``z`` starts with the
position ``x`` (the cells are polygons); a model says what follows it, how the stored
gains of a cell read, what the closed loop of a cell is, which robust rows its LP has, and
the small facts the stages ask about (the characteristic speed, a figure's label, the
exported function's arguments, a simulation's start state). One subclass per file in this
package, registered in :data:`polyplan.models.MODELS`.

The certificate evaluators are *not* here: they are registered per model in
:mod:`polyplan.certify`, so that what says "certified" shares no code with the LP.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar

import numpy as np

from ..frame import snap_relative


class Gains:
    """A cell's gains as typed values (each model defines its own frozen dataclass); read
    from the stored dict (``ControllerCell.gains``, ``controllers.json``) by
    :meth:`Model.gains`."""


class Model(ABC):
    """One robot model (a singleton: compare and key by identity).

    The class attributes are the model's facts; the methods its maths. ``docs/architecture.md``
    ("Adding a robot model") says what a new one must provide and what else must change.
    """

    # ------------------------------------------------------------------ identity

    #: the map's ``dynamics.model`` that selects the model (its key in ``MODELS``)
    key: ClassVar[str]
    #: the relative degree of ``h`` (of the position's input): an integrator chain is also
    #: selected by ``dynamics.order``
    order: ClassVar[int]
    #: ``dynamics.order`` alone selects this model (the integrator chains; not the unicycle,
    #: whose look-ahead point is first order)
    by_order: ClassVar[bool] = True
    #: what the model is, for documentation and messages
    name: ClassVar[str]

    # -------------------------------------------------------------- state layout

    #: dimension of the state ``z``
    state_dim: ClassVar[int]
    #: the position ``x`` in ``z``: always the first two entries
    position: ClassVar[slice] = slice(0, 2)
    #: the velocity ``v`` in ``z``; None when the state is the position alone
    velocity: ClassVar[slice | None]
    #: the parts of ``z``, each a 2-vector, in order: the exported function's arguments
    parts: ClassVar[tuple[str, ...]]
    #: an axis label per entry of ``z`` (the states figure)
    state_labels: ClassVar[tuple[str, ...]]
    #: the rows of the closed-loop field ``zdot`` that are the input ``u``
    input_rows: ClassVar[slice]

    # ---------------------------------------------------------------------- gains

    #: the map's gains (``gains`` section) the rows use, in the order ``controllers.json``
    #: stores them
    design_gain_names: ClassVar[tuple[str, ...]]
    #: the keys of a cell's gains (``ControllerCell.gains``, ``controllers.json``)
    gain_keys: ClassVar[tuple[str, ...]]

    # ---------------------------------------------------- facts the stages ask about

    #: the designs of FORMULATION 4 written for this model (``config.py`` checks the map's)
    designs: ClassVar[tuple[str, ...]]
    #: the design of a map that names none
    default_design: ClassVar[str]

    # ------------------------------------------------- what the map must give (config.py)

    #: how many values each of the map's gains needs (a gain not listed is refused)
    gain_lengths: ClassVar[dict[str, int]]
    #: the ``dynamics`` bounds and keys this model reads (another one given is refused)
    uses_bounds: ClassVar[tuple[str, ...]]
    #: the bounds and keys it cannot do without, each with why (appended to the error)
    needs_bounds: ClassVar[dict[str, str]]
    #: the ``dynamics`` keys it computes from the others (given by the map: refused, with why)
    derived_bounds: ClassVar[dict[str, str]] = {}
    #: the map keys that set the input box (what a message tells a user to raise)
    input_bound_keys: ClassVar[str] = "dynamics.input_bound"
    #: the robot's body is not its controlled point (the unicycle): its simulation follows
    #: the heading and the body's clearance, and its export takes the pose ``(x, y, th)``
    #: and returns its own inputs (:meth:`wheels`)
    has_body: ClassVar[bool] = False
    #: the numbers of a ``simulation.starts`` entry (``[x, y]``; the unicycle ``[x, y, th]``)
    start_values: ClassVar[tuple[str, ...]] = ("x", "y")
    #: the closed loop is ``zdot = -s z + c`` (``M = -s I``): ``simulate.py`` propagates it
    #: in closed form and its face crossings are formulas (else: matrix exponential and the
    #: bracketing search)
    closed_form: ClassVar[bool]
    #: relative degree 2 (FORMULATION 5b): a cell is certified for the states in its set
    #: ``E`` only, the states leaving a cell must enter the next cell's set (``handoff.py``),
    #: and a simulation's start is checked to lie in its cell's set
    hands_off: ClassVar[bool]
    #: synthesis finds every exit cell's largest landmark- and velocity-error radii
    #: ``rho*``, ``delta*`` (FORMULATION 4d; ``margins.py`` is written for this model's rows),
    #: in every design; the refine and report stages draw them
    radii: ClassVar[bool]
    #: its exit cells' rows, radius rows, dual LPs and tie-break forms can be built for many
    #: cells of one structure at once by ``synthesis/batch.py`` (written for this model's
    #: ``problem``, bit for bit), which the margin design then does
    batched_rows: ClassVar[bool] = False
    #: the input is the velocity (``xdot = u``): a bound on ``u`` bounds the speed, so a
    #: CLF decrease ``c_V V`` needs speed ``c_V V`` (the refine stage's slabs, the LP's hints)
    input_is_velocity: ClassVar[bool]
    #: what the closed-loop field figure draws
    field_label: ClassVar[str]
    #: the unit of ``|u|``
    input_unit: ClassVar[str]

    def __repr__(self) -> str:
        return f"<model {self.name} (order {self.order})>"

    def __reduce__(self):
        """Pickled (a process pool) or copied, a model is the registered singleton again."""
        from . import model_for

        return model_for, (self.key if not self.by_order else self.order,)

    @property
    def selector(self) -> str:
        """How messages name the model: ``order 1`` for an integrator chain, ``model
        unicycle`` otherwise."""
        return f"order {self.order}" if self.by_order else f"model {self.key}"

    # ------------------------------------------------- the map's dynamics section

    def derive_bounds(self, dynamics: Mapping[str, Any]) -> dict[str, float]:
        """The ``dynamics`` keys this model computes from the map's (:attr:`derived_bounds`),
        given the validated numbers ``dynamics``; none for the integrator chains."""
        return {}

    def stored_dynamics(self, dyn: Any) -> dict[str, Any] | None:
        """What ``controllers.json`` and the designs keep of ``dynamics`` beyond ``order``
        and the input and velocity sets (None: nothing, the integrator chains)."""
        return None

    def start_point(self, start: Sequence[float], dyn: Any) -> tuple[np.ndarray, str]:
        """The controlled point of a ``simulation.starts`` entry (its :attr:`start_values`),
        and how a message names the start ("" when the start is that point)."""
        return np.asarray(start[:2], dtype=float), ""

    def random_starts(self, points: np.ndarray, rng: np.random.Generator,
                      dyn: Any) -> list[np.ndarray]:
        """Random ``simulation.starts`` entries (:attr:`start_values`) for random controlled
        points ``points`` (N, 2), drawn after them from ``rng`` (the chains draw nothing)."""
        return list(points)

    def body(self, segments, fields, seg_index: np.ndarray, z: np.ndarray, start, dyn):
        """A robot whose body is not its controlled point (the unicycle): ``(headings,
        axle positions)`` at the samples ``z`` (segment ``seg_index`` of ``segments``;
        ``fields[k]``: the closed-loop field of segment ``k``'s cell) of a trajectory from
        ``start`` (a ``simulation.starts`` entry); None for the chains."""
        return None

    def wheels(self, u0, u1, th, dyn: Any):
        """A robot with a body (the unicycle): its own inputs ``(v, omega)`` of the
        controlled point's input ``u`` at heading ``th``; the chains have none."""
        raise NotImplementedError(f"the {self.name} has no wheels")

    def erosion(self, dyn: Any) -> float:
        """How much farther than ``robot.radius`` the walls are from the controlled point
        (0: the point is the body's centre)."""
        return 0.0


    def design_gains(self, g: Any) -> dict[str, list[float]]:
        """The map's gains (the ``gains`` section, or anything with those attributes) that
        this model's rows use, as ``controllers.json`` stores them."""
        return {name: list(getattr(g, name)) for name in self.design_gain_names}

    @abstractmethod
    def stored_gains(self, block: Callable[[str], np.ndarray]) -> dict[str, np.ndarray]:
        """A cell's gains from its solved decision vector (``block(name)``: the values of
        one block of ``theta``), keyed by :attr:`gain_keys`."""

    def frame_gains(self, design_gains: Mapping[str, Sequence[float]],
                    frame) -> dict[str, list[float]]:
        """The map's design gains in a cell's nondimensional ``frame``
        (:mod:`polyplan.frame`): each is a transversal polynomial's coefficients ``[k_0 ..
        k_{r-1}]`` (FORMULATION 6) whose ``k_i`` is a rate to the power ``r - i``."""
        T = frame.time
        return {name: [float(snap_relative(float(g) * T ** (len(K) - i)))
                       for i, g in enumerate(K)] for name, K in design_gains.items()}

    @abstractmethod
    def gains_to_map(self, stored: Mapping[str, np.ndarray], frame) -> dict[str, np.ndarray]:
        """A cell's gains solved in ``frame`` (keys :attr:`gain_keys`) in map units (the
        same numbers in every frame: the frame's time unit divided out)."""

    def boxes_in_frame(self, input_set, velocity_set, frame):
        """The input set (the ``order``-th derivative of ``x``) and the velocity set in
        ``frame`` (either may be None)."""
        return (None if input_set is None else input_set.in_frame(frame, self.order),
                None if velocity_set is None else velocity_set.in_frame(frame, 1))

    @abstractmethod
    def gains(self, stored: Mapping[str, Any]) -> Gains:
        """A cell's typed gains from the stored dict (keys :attr:`gain_keys`)."""

    # ---------------------------------------------------------------- closed loop

    @abstractmethod
    def closed_loop(self, spec, gains: Gains) -> tuple[np.ndarray, np.ndarray]:
        """``(M, c)`` of the cell's closed loop ``zdot = M z + c`` (FORMULATION 6)."""

    @abstractmethod
    def law_input(self, gains: Gains, landmarks: np.ndarray, x: Sequence, v: Sequence | None):
        """The input ``(u_0, u_1)`` of the cell's feedback law at the position ``x = (x_0,
        x_1)`` (and velocity ``v``), component by component: the same sums in the same order
        whether the components are numpy arrays or CasADi expressions (``export.py``)."""

    # --------------------------------------------------------------- constraints

    @abstractmethod
    def velocity_set(self, dyn: Any):
        """The velocity box of the map's ``dynamics`` section (a ``BoxSet``), or None."""

    @abstractmethod
    def problem(self, cell, frame, design_gains: Mapping[str, Sequence[float]], input_set,
                velocity_set, weights: Mapping[str, float], **options):
        """The cell's robust LP (a ``CellProblem``; FORMULATION 4a/4b); ``cell``, the input
        and velocity sets in the cell's nondimensional ``frame`` (:mod:`polyplan.frame`; an
        origin alone: a frame of unit 1); ``options`` are the model's own (its generator's
        keyword arguments)."""

    def with_errors(self, problem, rho: float, delta: float, progress_rho: float | None = None):
        """A model with :attr:`radii`: ``problem`` (built without errors) robust to landmark
        errors of radius ``rho`` (``progress_rho`` for the progress row) and velocity errors
        of radius ``delta`` (FORMULATION 4d): the same as building it with those options."""
        raise NotImplementedError(f"the {self.name} has no error radii")

    # ----------------------------------------------------------------- simulation

    @abstractmethod
    def characteristic_speed(self, input_bound: float | None,
                             velocity_bound: float | None) -> float:
        """The speed the default time limits are measured in: map size / this."""

    @abstractmethod
    def start_state(self, x0: np.ndarray, v0=None) -> np.ndarray:
        """The state ``z0`` of a simulation from position ``x0`` (with velocity ``v0``)."""

    def start_velocity(self, z0: np.ndarray) -> list[float] | None:
        """The velocity part of ``z0`` (a trajectory's ``start_velocity``), or None."""
        return None if self.velocity is None else list(map(float, z0[self.velocity]))

    @abstractmethod
    def velocity_of(self, z: np.ndarray, zdot: np.ndarray) -> np.ndarray:
        """``xdot`` at the state ``z`` where the closed-loop field is ``zdot``."""
