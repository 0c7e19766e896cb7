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
    in mm (the sample axis last and contiguous, so reductions over samples do
    not depend on how many poses are evaluated together), and ``ok`` of shape
    ``(n_poses, n_samples)``, False where the perturbed machine cannot assemble
    (``pos`` is NaN there, and nowhere else).
``jacobian(model, q)``
    The error Jacobian, shape ``(n_poses, n_outputs, n_sources)``, mm per mm
    for linear sources and mm per rad for angular sources.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

__all__ = [
    "ErrorSource",
    "Mechanism",
    "MODELS",
    "UnreachableError",
    "check_model",
]

MODELS = ("chain-sum", "closed-loop")
GROUP_UNITS = {"linear": "mm", "angular": "rad"}


class UnreachableError(ValueError):
    """A requested pose cannot be reached by the nominal machine."""


def check_model(model: str, owner: str = "the mechanism") -> str:
    if model not in MODELS:
        allowed = ", ".join(repr(m) for m in MODELS)
        raise ValueError(
            f"The 'model' parameter of {owner} must be one of {allowed}. Got {model!r} instead."
        )
    return model


@dataclass(frozen=True)
class ErrorSource:
    """One geometric error source.

    Parameters
    ----------
    name : str
        Identifier used in study files and CSVs (e.g. ``"Lb1"``).
    group : {"linear", "angular"}
        Unit group of DESIGN.md / paper eq. 10 (mm or rad).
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
    #: output coordinate names, e.g. ("x", "z")
    outputs: ClassVar[tuple[str, ...]]
    #: True when the nominal geometry is inferred rather than published
    geometry_inferred: ClassVar[bool] = False
    #: True when poses are given in task space (points) and solved by IK
    task_space: ClassVar[bool] = True

    # ------------------------------------------------------------------ meta
    @classmethod
    def examples(cls) -> list["Mechanism"]:
        """Representative instances, for the registry contract tests and ``kinsens list``."""
        return [cls()]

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
        """Nominal end-effector position, shape (n_poses, n_outputs), mm."""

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

        ``e`` has shape (n_outputs, n_poses, n_samples), mm: the perturbed
        position minus the nominal one (same model, ``dp = 0``).
        """
        q = np.atleast_2d(np.asarray(q, dtype=float))
        dp = np.atleast_2d(np.asarray(dp, dtype=float))
        pos, ok = self.perturbed_position(model, q, dp)
        # the unperturbed machine through the same exact map, so that a zero
        # error vector gives exactly zero error
        nominal, _ = self.perturbed_position(model, q, np.zeros((1, dp.shape[1])))
        return pos - nominal, ok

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
