"""kinsens: which geometric errors of a manipulator really matter?

Deterministic, Jacobian-based sensitivity indices (SI, G, VG) of a published
method, cross-checked by Monte-Carlo tolerance perturbations pushed through the
exact nonlinear kinematics and analysed with global sensitivity methods.
"""

__version__ = "0.1.0"
