"""What a trained model is: its configuration and its parameters, as plain data.

These dataclasses are what training (:mod:`hgp_ppl.training`,
:mod:`hgp_ppl.gpdm`) produces and what saving, loading, plotting and the
models read.  They live apart from the trainers so that those readers do not
import the training code.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .data import DYNAMICS  # noqa: F401  (re-exported: the trainer and model files check against it)
from .hierarchy import TreeSpec
from .kernels import RBFBiasParams

# ---------------------------------------------------------------- how a fit went


@dataclass(frozen=True)
class FitStats:
    """How one training run went: what ``hgp-ppl train --json`` writes.

    Not part of a model file: a loaded model has ``stats`` None.
    ``fit_seconds`` excludes compilation, which is ``compile_seconds``.
    """

    iterations: int  # L-BFGS iterations done
    objective: float  # final objective (negative log posterior)
    fit_seconds: float
    compile_seconds: float
    converged: bool  # stopped by the tolerance before the iteration limit

    def to_json(self) -> dict:
        """The stats as JSON: iterations, objective, fit and compile seconds, converged."""
        return {"iterations": int(self.iterations), "objective": float(self.objective),
                "fit_seconds": float(self.fit_seconds), "compile_seconds": float(self.compile_seconds),
                "converged": bool(self.converged)}


# ---------------------------------------------------------------- H-GPLVM


@dataclass(frozen=True)
class FitConfig:
    # L-BFGS iterations.  GPmat's demWalkRun1 runs 1000; stopping at 300 generalises
    # better to novel walking poses (chosen on 07_walk_1 and 08_11, never on the
    # 35_01 test frames; see docs/reproduce-novel-pose.md).
    """H-GPLVM training options: L-BFGS-B ``iterations`` and ``tolerance``, the
    fixed noises and biases (``inner_noise``, ``inner_bias``), the leaves' initial
    noise, the dynamics prior's kernel (``dynamics_noise``,
    ``dynamics_inverse_width``, ``dynamics_variance``), the progress ``chunk``, and
    the ``seed`` and ``init_jitter`` of the PCA initialisation.

    Sparse nodes (:mod:`hgp_ppl.sparse`): ``inducing`` inducing inputs for every
    node (0: full GPs, the default; the root's count applies to each
    activity's root), ``inducing_per_node`` overrides it node by node
    (``(("left_arm", 60), ("root", 0))``: 0 is a full GP), and
    ``approximation`` names the sparse likelihood (``"vfe"``, the default;
    ``"fitc"`` or ``"dtc"``).  A node with at least as many inducing inputs as
    training frames is a full GP."""

    iterations: int = 300
    inner_noise: float = 1e-3  # fixed white noise of inner nodes and roots (GPmat: 1e-6)
    inner_bias: float = 1e-6  # fixed, negligible
    leaf_noise_init: float = 1e-2
    dynamics_noise: float = 1e-5
    dynamics_inverse_width: float = 1.0
    dynamics_variance: float = 1.0
    tolerance: float = 1e-9  # L-BFGS-B ftol: relative objective change that counts as converged
    chunk: int = 25  # iterations between progress-bar postfix updates and callbacks
    seed: int = 0
    init_jitter: float = 1e-4  # seeded perturbation of the PCA initialisation (breaks ties)
    inducing: int = 0  # inducing inputs per node (each root too); 0: full GPs
    inducing_per_node: tuple[tuple[str, int], ...] = ()  # (node, M) overrides of ``inducing``
    approximation: str = "vfe"  # the sparse nodes' likelihood: vfe, fitc or dtc

    def inducing_for(self, node: str, frames: int) -> int:
        """How many inducing inputs ``node`` gets with ``frames`` training frames: 0 for a full GP."""
        m = dict(self.inducing_per_node).get(node, self.inducing)
        return 0 if m <= 0 or m >= frames else int(m)


@dataclass
class Activity:
    """One training activity: its name, AMC frame numbers, rows in the stacked
    data, and its root's dynamics prior (:data:`DYNAMICS`)."""

    name: str
    frame_numbers: np.ndarray
    rows: tuple[int, int]  # [start, stop) in the stacked training frames
    dynamics: str = "periodic"  # the root's dynamics prior: "periodic" (a cycle) or "rbf" (a one-off motion)


@dataclass
class TrainedHGPLVM:
    """Everything a trained model is: plain NumPy arrays and a tree (saveable)."""

    tree: TreeSpec
    activities: list[Activity]
    poses: np.ndarray  # (N, P) training poses, pose-vector order
    leaf_channels: dict[str, np.ndarray]  # leaf -> pose-vector indices
    leaf_mean: dict[str, np.ndarray]
    leaf_scale: dict[str, np.ndarray]
    latents: dict[str, np.ndarray]  # non-root node -> (N, q)
    root_latents: list[np.ndarray]  # per activity (N_a, q)
    # Non-root node -> params (NumPy leaves).  Inner nodes and roots hold their
    # fixed bias and noise (``config.inner_bias``, ``config.inner_noise``) too.
    kernels: dict[str, RBFBiasParams]
    root_kernels: list[RBFBiasParams]
    config: FitConfig
    # Sparse nodes only (``config.inducing_for``): node -> inducing inputs (M, q),
    # and activity -> its root's inducing inputs.
    inducing: dict[str, np.ndarray] = field(default_factory=dict)
    root_inducing: dict[int, np.ndarray] = field(default_factory=dict)
    # The objective (negative log posterior) at the start, then after each iteration.
    objective: np.ndarray = field(default_factory=lambda: np.zeros(0))
    converged: bool = False
    stats: FitStats | None = None  # set by training, not saved


# ---------------------------------------------------------------- GPDM


@dataclass(frozen=True)
class GPDMConfig:
    """GPDM baseline training options: L-BFGS ``iterations`` and the ``seed``."""

    iterations: int = 300  # L-BFGS iterations
    seed: int = 0


@dataclass
class TrainedGPDM:
    """One activity's trained GPDM: its ``name``, the training ``frame_numbers``
    and ``poses`` (N, P), the poses' normalisation ``mean`` and ``scale`` (P,),
    the ``latents`` (N, q), the observation kernel's and the dynamics kernel's
    log-parameters, the ``objective`` after each iteration, and the training
    ``stats`` (set by training, not saved)."""

    name: str
    frame_numbers: np.ndarray
    poses: np.ndarray  # (N, P)
    mean: np.ndarray  # (P,)
    scale: np.ndarray  # (P,)
    latents: np.ndarray  # (N, q)
    observation_kernel: RBFBiasParams  # log-parameters; the inverse width is fixed at 1 (log 0)
    dynamics_kernel: np.ndarray  # log [rbf var, rbf inverse width, linear var, unused]
    objective: np.ndarray = field(default_factory=lambda: np.zeros(0))  # after each iteration
    stats: FitStats | None = None  # set by training, not saved
