"""The mechanism contract.

A mechanism is a small class that states its nominal geometry (keyword
arguments, mm and rad), names its error sources, and exposes pure, vectorised
kinematics. Every mechanism offers the two error models of the study:

``"chain-sum"``
    The paper's model (eq. 25-30): every kinematic chain is an open serial
    chain; each source moves the end-effector by its own chain's derivative and
    the contributions of all chains are added. For a serial arm it is the usual
    serial error map.
``"closed-loop"``
    The physical machine: actuated joints at their commanded (nominal IK)
    values, geometry perturbed, end-effector where the closure equations of the
    perturbed machine put it. For a serial arm it coincides with chain-sum.

Array conventions
-----------------
``q``
    Poses, shape ``(n_poses, n_joints)``: the nominal joint coordinates of each
    workspace pose (rad or mm as the joint requires).
``dp``
    Error vectors, shape ``(n_samples, n_sources)``, in internal units (mm for
    the linear group, rad for the angular group), in :attr:`Mechanism.sources`
    order.
``perturbed_position(model, q, dp)``
    Returns ``(pos, ok)``: ``pos`` of shape ``(n_outputs, n_poses, n_samples)``
    in the outputs' internal units (mm for position outputs; for orientation
    outputs the rotation vector of ``R_perturbed R_nominal^T`` in rad, see
    :func:`rotation_error`) (the sample axis last and contiguous, so reductions over samples do
    not depend on how many poses are evaluated together), and ``ok`` of shape
    ``(n_poses, n_samples)``, False where the perturbed machine cannot assemble
    (``pos`` is NaN there, and nowhere else).
``jacobian(model, q)``
    The error Jacobian, shape ``(n_poses, n_outputs, n_sources)``: output
    unit per source unit (mm/mm, mm/rad, rad/mm, rad/rad).

Outputs and units
-----------------
A mechanism declares its outputs in :attr:`Mechanism.output_groups`: one
:class:`OutputGroup` per unit (``position`` in mm, ``orientation`` in rad).
Norms, joint (multivariate) Sobol targets, the paper's ``Se`` and every spec
are taken within one group only: mm are never added to rad. A position-only
mechanism declares ``outputs = ("x", "z")`` and gets one position group.

Adding a mechanism
------------------
Write one module in ``kinsens/mechanisms/`` with a class decorated by
:func:`register`; the package imports every module in its folder, so nothing
else is edited. The contract test (``tests/test_mechanism_contract.py``) then
checks its Jacobians against central differences at its
:meth:`Mechanism.example_poses`, for every model it declares.
"""

from __future__ import annotations

import threading
import weakref
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from kinsens._validation import check_choice, check_int
from kinsens.seeds import as_generator

__all__ = [
    "ARCSEC_PER_RAD",
    "ErrorSource",
    "JointSpaceMechanism",
    "MECHANISMS",
    "Mechanism",
    "MODELS",
    "OutputGroup",
    "SingularPoseError",
    "UnreachableError",
    "check_limits",
    "check_model",
    "register",
    "rotation_error",
]

MODELS = ("chain-sum", "closed-loop")
#: orientation errors are rad inside and arcsec in the files (docs/outputs.md)
ARCSEC_PER_RAD = 180.0 * 3600.0 / np.pi
GROUP_UNITS = {"linear": "mm", "angular": "rad"}

#: the registry: key -> class; filled by :func:`register`
MECHANISMS: dict[str, type[Mechanism]] = {}


def register(cls):
    """Class decorator: add a :class:`Mechanism` subclass to :data:`MECHANISMS` under ``cls.name``."""
    if not (isinstance(cls, type) and issubclass(cls, Mechanism)):
        raise TypeError(f"register expects a Mechanism subclass. Got {cls!r} instead.")
    key = getattr(cls, "name", None)
    if not isinstance(key, str) or not key:
        raise TypeError(f"{cls.__name__} must set a class attribute 'name' (its registry key).")
    if key in MECHANISMS and MECHANISMS[key] is not cls:
        raise ValueError(f"a mechanism named {key!r} is already registered ({MECHANISMS[key].__name__}).")
    MECHANISMS[key] = cls
    return cls


@dataclass(frozen=True)
class OutputGroup:
    """Outputs sharing one unit.

    Parameters
    ----------
    name : {"position", "orientation"}
    outputs : tuple of str
        Output coordinate names, e.g. ``("x", "z")`` or ``("rx", "ry", "rz")``.
    unit : {"mm", "rad"}
        Internal unit of the outputs.
    norm : str
        Label of the group's error norm output: ``"norm"`` for position,
        ``"rot_norm"`` for orientation (docs/outputs.md).
    joint : str
        Label of the group's joint (multivariate) Sobol target: the output names
        concatenated for position (``"xz"``, ``"xyz"``), ``"rot"`` for
        orientation.
    """

    name: str
    outputs: tuple[str, ...]
    unit: str
    norm: str
    joint: str


def position_group(outputs) -> OutputGroup:
    outputs = tuple(outputs)
    return OutputGroup("position", outputs, "mm", "norm", "".join(outputs))


def orientation_group(outputs=("rx", "ry", "rz")) -> OutputGroup:
    return OutputGroup("orientation", tuple(outputs), "rad", "rot_norm", "rot")


class UnreachableError(ValueError):
    """A requested pose cannot be reached by the nominal machine."""


class SingularPoseError(ValueError):
    """A pose where the nominal machine is singular (its error Jacobian does not exist)."""


def rotation_error(R_pert: np.ndarray, R_nom: np.ndarray) -> np.ndarray:
    """Rotation vector of ``R_pert @ R_nom.T`` (base frame), rad.

    Parameters
    ----------
    R_pert, R_nom : ndarray, shape (..., 3, 3), broadcastable

    Returns
    -------
    ndarray, shape (..., 3)
        Axis times angle, angle in [0, pi]: exact, not a small-angle
        approximation (scipy's quaternion route, accurate near 0 and pi).
    """
    from scipy.spatial.transform import Rotation

    R = np.einsum("...ij,...kj->...ik", R_pert, R_nom)
    shape = R.shape[:-2]
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(shape + (3,))


#: per-sample preparations of read-only sample blocks, least recently used first:
#: {id(rows): (weakref to rows, {key: (value, bytes)})}
_PER_SAMPLE: dict = {}
#: at most this many bytes of preparations are kept per process (the least recently used blocks are dropped first)
PER_SAMPLE_MAX_BYTES = 128 * 2**20
_PER_SAMPLE_LOCK = threading.RLock()  # re-entrant: a weakref callback may run inside the locked section


def _forget(ident: int) -> None:
    with _PER_SAMPLE_LOCK:
        _PER_SAMPLE.pop(ident, None)


def per_sample(rows: np.ndarray, key, build):
    """``build()``, a tuple of new arrays that depends only on the sample rows ``rows`` and on ``key`` (hashable:
    the model and the nominal geometry), kept while ``rows`` lives if ``rows`` is read-only.

    A Saltelli design's assembled blocks are read-only and kept by the process
    (:meth:`kinsens.montecarlo.designs.SaltelliRows.blocks`): every chunk task
    of the process evaluates the same row objects at other poses, so a
    mechanism's per-machine geometry (perturbed parameters, cos/sin of the
    offsets, contiguous copies) is built once per block instead of once per
    chunk. The values are the same either way (the same operations on the same rows).

    The contract: a read-only ``rows`` does not change while it lives (kinsens'
    blocks own their memory privately). A writable array, which may change under
    the same identity, is built afresh; so is a value that shares memory with
    ``rows`` (it would keep ``rows`` alive) or that is over the byte bound by
    itself. Safe to call from several threads (the threading and dask
    backends): two threads may both build a missing value, never return a wrong one.
    """
    if rows.flags.writeable:
        return build()
    ident = id(rows)
    with _PER_SAMPLE_LOCK:
        entry = _PER_SAMPLE.get(ident)
        if entry is not None and entry[0]() is rows:
            _PER_SAMPLE[ident] = _PER_SAMPLE.pop(ident)  # the most recently used
            if key in entry[1]:
                return entry[1][key][0]
    value = build()
    size = sum(a.nbytes for a in value)
    if size > PER_SAMPLE_MAX_BYTES or any(np.may_share_memory(a, rows) for a in value):
        return value
    with _PER_SAMPLE_LOCK:
        entry = _PER_SAMPLE.get(ident)
        if entry is None or entry[0]() is not rows:
            entry = (weakref.ref(rows, lambda _, ident=ident: _forget(ident)), {})
        _PER_SAMPLE.pop(ident, None)
        _PER_SAMPLE[ident] = entry  # the most recently used
        entry[1][key] = (value, size)
        total = sum(b for _, kept in _PER_SAMPLE.values() for _, b in kept.values())
        for other in list(_PER_SAMPLE):  # the least recently used blocks first, never this one
            if total <= PER_SAMPLE_MAX_BYTES:
                break
            if other != ident:
                total -= sum(b for _, b in _PER_SAMPLE.pop(other)[1].values())
        while total > PER_SAMPLE_MAX_BYTES and len(entry[1]) > 1:  # this block's other preparations, oldest first
            total -= entry[1].pop(next(k for k in entry[1] if k != key))[1]
    return value


def check_model(model: str, owner: str = "the mechanism") -> str:
    """``model`` if it is one of :data:`MODELS`, else ValueError (the one message shape)."""
    return check_choice(model, MODELS, "model", owner)


@dataclass(frozen=True)
class ErrorSource:
    """One geometric error source.

    Parameters
    ----------
    name : str
        Identifier used in study files and CSVs (e.g. ``"Lb1"``).
    group : {"linear", "angular"}
        Unit group of paper eq. 10, docs/theory.md §1 (mm or rad).
    description : str
        What the source is, in words.
    closed_loop : str
        What the source physically perturbs in the closed-loop model.
    """

    name: str
    group: str
    description: str
    closed_loop: str = ""

    @property
    def unit(self) -> str:
        return GROUP_UNITS[self.group]


class Mechanism(ABC):
    """Base class of every mechanism in :data:`kinsens.mechanisms.MECHANISMS`."""

    #: registry key
    name: ClassVar[str]
    #: output coordinate names, e.g. ("x", "z"), in Jacobian row order; the
    #: concatenation of :attr:`output_groups`
    outputs: ClassVar[tuple[str, ...]]
    #: error models this mechanism implements (a serial arm: both coincide)
    models: ClassVar[tuple[str, ...]] = MODELS
    #: True when the nominal geometry is inferred rather than published
    geometry_inferred: ClassVar[bool] = False
    #: what the report says where the geometry is inferred: where it comes from
    geometry_note: ClassVar[str] = ("This geometry is not a published one: it is kinsens' representative default "
                                    "for this kind of machine (see the mechanism's documentation).")
    #: True when poses are given in task space (points) and solved by IK
    task_space: ClassVar[bool] = True

    # ------------------------------------------------------------------ meta
    @property
    def default_geometry_inferred(self) -> bool:
        """True where this machine has the class' inferred default geometry (:attr:`geometry_inferred`, and
        :meth:`geometry` equal to that of the class' default instance): the report's ":attr:`geometry_note`"
        applies. A study that gives its own dimensions is not told they are kinsens' default."""
        if not self.geometry_inferred:
            return False
        try:
            mine, default = self.geometry(), type(self)().geometry()
            return mine.keys() == default.keys() and all(
                np.array_equal(np.asarray(mine[k]), np.asarray(default[k])) for k in mine)
        except Exception:  # noqa: BLE001 - no default instance to compare with: keep the note
            return True

    @classmethod
    def examples(cls) -> list[Mechanism]:
        """Representative instances, for the registry contract tests and ``kinsens list``."""
        return [cls()]

    @property
    def output_groups(self) -> tuple[OutputGroup, ...]:
        """The outputs by unit group; default: every output is a position in mm."""
        return (position_group(self.outputs),)

    @property
    def output_labels(self) -> tuple[str, ...]:
        """Every Monte-Carlo output: the coordinates, then one error norm per output group."""
        return tuple(self.outputs) + tuple(g.norm for g in self.output_groups)

    def group_rows(self) -> list[tuple[OutputGroup, list[int]]]:
        """Each output group with the indices of its rows in :attr:`outputs`."""
        outs = list(self.outputs)
        return [(g, [outs.index(o) for o in g.outputs]) for g in self.output_groups]

    @property
    def task_coordinates(self) -> tuple[str, ...]:
        """Names of the task coordinates that :meth:`inverse` takes (columns of its points)."""
        return tuple(g for g in self.group_rows()[0][0].outputs)

    @property
    def task_units(self) -> tuple[str, ...]:
        """Internal unit of every task coordinate, "mm" or "rad" (angles are deg in files)."""
        return ("mm",) * len(self.task_coordinates)

    def task_columns(self) -> list[tuple[str, float]]:
        """``(file column, factor)`` of every task coordinate: ``x_mm`` (x 1), ``rx_deg`` (x 180/pi)."""
        return [(f"{c}_deg", 180.0 / np.pi) if u == "rad" else (f"{c}_mm", 1.0)
                for c, u in zip(self.task_coordinates, self.task_units)]

    def home_task(self) -> dict[str, float]:
        """Task coordinates of the home pose (mm, rad): the values a workspace holds fixed when not given."""
        raise NotImplementedError(f"{type(self).__name__} has no home pose: give every task coordinate a range "
                                  "or a value")

    def example_poses(self) -> np.ndarray:
        """A few nominal poses (n_poses, n_joints) inside the workspace, for the contract tests."""
        raise NotImplementedError(f"{type(self).__name__} must implement example_poses()")

    @property
    @abstractmethod
    def sources(self) -> tuple[ErrorSource, ...]:
        """The error sources, in Jacobian column order."""

    @property
    @abstractmethod
    def joint_names(self) -> tuple[str, ...]:
        """Names of the pose coordinates (columns of ``q``)."""

    @property
    def source_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.sources)

    @property
    def groups(self) -> np.ndarray:
        """Unit group of every source, shape (n_sources,)."""
        return np.array([s.group for s in self.sources])

    @property
    def n_sources(self) -> int:
        return len(self.sources)

    @abstractmethod
    def geometry(self) -> dict[str, float]:
        """Nominal geometry as a flat mapping (mm, rad), for reports."""

    def describe(self) -> str:
        geo = ", ".join(f"{k}={v:g}" for k, v in self.geometry().items())
        return f"{self.name}({geo})"

    # ------------------------------------------------------------ kinematics
    @abstractmethod
    def forward(self, q: np.ndarray) -> np.ndarray:
        """Nominal end-effector position, shape (n_poses, n_position_outputs), mm."""

    def inverse(self, points: np.ndarray) -> np.ndarray:
        """Nominal joint coordinates for task-space points, (n_poses, n_joints).

        Raises :class:`UnreachableError` naming the first unreachable point.
        """
        raise NotImplementedError(f"{self.name} has no inverse kinematics; give poses in joint space")

    def limit_violations(self, q: np.ndarray) -> list[str]:
        """Human-readable joint-limit violations of each pose ('' if none)."""
        return [""] * len(np.atleast_2d(q))

    @abstractmethod
    def perturbed_position(self, model: str, q: np.ndarray, dp: np.ndarray):
        """Exact end-effector position of perturbed machines; see module doc."""

    @abstractmethod
    def jacobian(self, model: str, q: np.ndarray) -> np.ndarray:
        """Error Jacobian, shape (n_poses, n_outputs, n_sources)."""

    def error(self, model: str, q: np.ndarray, dp: np.ndarray):
        """End-effector error of perturbed machines, ``(e, ok)``.

        ``e`` has shape (n_outputs, n_poses, n_samples): the perturbed
        position minus the nominal one (same model, ``dp = 0``), mm. A
        mechanism with orientation outputs overrides this to return the
        rotation vector of ``R_perturbed R_nominal^T`` (rad) in those rows.
        """
        q = np.atleast_2d(np.asarray(q, dtype=float))
        dp = np.atleast_2d(np.asarray(dp, dtype=float))
        pos, ok = self.perturbed_position(model, q, dp)
        # the unperturbed machine through the same exact map, so that a zero
        # error vector gives exactly zero error
        nominal, _ = self.perturbed_position(model, q, np.zeros((1, dp.shape[1])))
        return pos - nominal, ok

    def kept_floats(self, model: str) -> int:
        """Floats per sample row that the compiled kernel of ``model`` keeps for a read-only sample block
        (:func:`per_sample`), for the memory estimate; 0 where it keeps nothing."""
        return 0

    # -------------------------------------------------------------- helpers
    def _check_dp(self, dp: np.ndarray) -> np.ndarray:
        dp = np.atleast_2d(np.asarray(dp, dtype=float))
        if dp.ndim != 2 or dp.shape[1] != self.n_sources:
            raise ValueError(
                f"The 'dp' parameter of {self.name} must have shape (n_samples, {self.n_sources}). "
                f"Got {dp.shape} instead."
            )
        return dp

    def _check_q(self, q: np.ndarray) -> np.ndarray:
        q = np.atleast_2d(np.asarray(q, dtype=float))
        if q.ndim != 2 or q.shape[1] != len(self.joint_names):
            raise ValueError(
                f"The 'q' parameter of {self.name} must have shape (n_poses, {len(self.joint_names)}). "
                f"Got {q.shape} instead."
            )
        return q


_GRID_MAX_POSES = 1_000_000


def check_limits(limits, n: int, name: str, owner: str, unit_hint: str) -> np.ndarray:
    """``limits`` as a float array (n, 2) of finite ``lo < hi`` pairs."""
    try:
        arr = np.asarray(limits, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f"The '{name}' parameter of {owner} must be a list of {n} (lo, hi) pairs ({unit_hint}). "
            f"Got {limits!r} instead."
        ) from None
    if arr.shape != (n, 2):
        raise ValueError(
            f"The '{name}' parameter of {owner} must be a list of {n} (lo, hi) pairs ({unit_hint}). "
            f"Got shape {arr.shape} instead."
        )
    if not np.all(np.isfinite(arr)) or not np.all(arr[:, 0] < arr[:, 1]):
        raise ValueError(
            f"The '{name}' parameter of {owner} must hold finite pairs with lo < hi. "
            f"Got {arr.tolist()} instead."
        )
    return arr


class JointSpaceMechanism(Mechanism):
    """Base of mechanisms posed in joint space (serial arms, open chains).

    Subclasses set ``self._limits`` (n_joints, 2) with :func:`check_limits` and
    ``self._joint_units`` (a "rad"/"mm" tuple) in ``__init__``; the workspace is
    then a grid or random sample within the joint limits.
    """

    task_space: ClassVar[bool] = False

    _limits: np.ndarray
    _joint_units: tuple[str, ...]

    @property
    def joint_limits(self) -> np.ndarray:
        """Joint limits, shape (n_joints, 2): ``(lo, hi)`` in rad or mm."""
        return self._limits.copy()

    @property
    def joint_units(self) -> tuple[str, ...]:
        """Internal unit of every joint, "rad" (revolute) or "mm" (prismatic)."""
        return tuple(self._joint_units)

    def sample_poses(self, n, seed=None) -> np.ndarray:
        """Uniform random poses within the joint limits.

        Parameters
        ----------
        n : int
            Number of poses (>= 1).
        seed : int, SeedSequence, Generator or None
            Normalised by :func:`kinsens.seeds.as_generator`.

        Returns
        -------
        q : ndarray, shape (n, n_joints)
            rad for revolute / angular joints, mm for prismatic ones.
        """
        owner = f"{type(self).__name__}.sample_poses"
        n = check_int(n, "n", owner, minimum=1)
        rng = as_generator(seed)
        lo, hi = self._limits[:, 0], self._limits[:, 1]
        return rng.uniform(lo, hi, size=(n, len(lo)))

    def grid_poses(self, n_per_joint) -> np.ndarray:
        """A full tensor grid of poses within the joint limits.

        Every joint takes ``n_per_joint`` equally spaced values from its lower
        to its upper limit (the midpoint when ``n_per_joint == 1``); the grid
        is their Cartesian product, so it holds ``n_per_joint ** n_joints``
        poses — it grows exponentially with the number of joints (a 6-joint
        arm with 10 values per joint already gives 10^6 poses). Grids above
        10^6 poses are refused; use :meth:`sample_poses` instead.

        Returns
        -------
        q : ndarray, shape (n_per_joint ** n_joints, n_joints)
            The last joint varies fastest.
        """
        owner = f"{type(self).__name__}.grid_poses"
        m = check_int(n_per_joint, "n_per_joint", owner, minimum=1)
        k = self._limits.shape[0]
        if m**k > _GRID_MAX_POSES:
            raise ValueError(
                f"The 'n_per_joint' parameter of {owner} gives {m}^{k} = {m**k} poses, more than "
                f"{_GRID_MAX_POSES}. Got {m} instead; use sample_poses for large pose sets."
            )
        if m == 1:
            axes = [np.array([0.5 * (lo + hi)]) for lo, hi in self._limits]
        else:
            axes = [np.linspace(lo, hi, m) for lo, hi in self._limits]
        mesh = np.meshgrid(*axes, indexing="ij")
        return np.stack([g.ravel() for g in mesh], axis=-1)

    def example_poses(self) -> np.ndarray:
        """Six generic poses drawn within the joint limits (a fixed seed)."""
        return self.sample_poses(6, np.random.default_rng(11))

    def limit_violations(self, q):
        """For each pose, '' or a description of the joint limits it violates."""
        q = self._check_q(q)
        lo, hi = self._limits[:, 0], self._limits[:, 1]
        tol = 1e-12
        bad = (q < lo - tol) | (q > hi + tol)
        out = []
        for row, b in zip(q, bad):
            msgs = []
            for j in np.flatnonzero(b):
                name = self.joint_names[j]
                if self._joint_units[j] == "rad":
                    msgs.append(
                        f"{name} = {np.degrees(row[j]):.2f} deg outside "
                        f"[{np.degrees(lo[j]):g}, {np.degrees(hi[j]):g}] deg"
                    )
                else:
                    msgs.append(f"{name} = {row[j]:g} mm outside [{lo[j]:g}, {hi[j]:g}] mm")
            out.append("; ".join(msgs))
        return out


