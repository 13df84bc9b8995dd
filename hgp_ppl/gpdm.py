"""The GPDM baseline (Wang, Fleet & Hertzmann): one Gaussian process dynamical
model per training activity, searched with the same APF.

Per activity, a 2-D latent trajectory X (PCA initialisation) with

- an observation GP, latent -> 50-D pose (centred and scaled per channel):
  RBF + bias + white kernel with learned parameters;
- a first-order dynamics GP, x_t -> x_{t+1}: RBF + linear kernel plus a
  fixed white noise (:data:`DYNAMICS_NOISE`), and x_1 ~ N(0, I);

the observation kernel's inverse width is fixed at 1, which pins the latent
scale (left free, the latents collapse onto a point);

and the latents and kernel parameters optimised jointly (MAP, L-BFGS,
float64), with the 1/θ priors of Wang et al. on the positive parameters (flat
in the log-parameters optimised here).

:class:`GPDMModel` speaks the sampler protocol (``samplers.base.ModelProtocol``)
as a tree with one node: a particle holds an activity and a latent point of that
activity's GPDM, its pose is the observation GP's mean there.  So the APF
over the union of the GPDMs' latent spaces is the very same APF code, with
nothing to back off to.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from .acclaim import Skeleton
from .data import Trial
from .errors import DataError
from .gp import JITTER, LOG_2PI, posterior, predict
from .kernels import RBFBiasParams, rbf, rbf_bias
from .kinematics import MARKER_NAMES, build_markers, markers
from .observation import Markers3D
from .pose import pose_layout
from .training import pca_embed

_PAD = 1e3
DYNAMICS_NOISE = 1e-2  # fixed white noise of the dynamics GP (latents have unit scale)


@dataclass(frozen=True)
class GPDMConfig:
    iterations: int = 300
    seed: int = 0


@dataclass
class TrainedGPDM:
    name: str
    frame_numbers: np.ndarray
    poses: np.ndarray  # (N, P)
    mean: np.ndarray  # (P,)
    scale: np.ndarray  # (P,)
    latents: np.ndarray  # (N, q)
    observation_kernel: RBFBiasParams
    dynamics_kernel: np.ndarray  # log [rbf var, rbf inverse width, linear var, unused]
    objective: np.ndarray = field(default_factory=lambda: np.zeros(0))


def _dynamics_kernel(log_p, X1, X2):
    rbf_part = rbf(X1, X2, log_p[0], log_p[1])
    return rbf_part + jnp.exp(log_p[2]) * X1 @ X2.T


def gpdm_negative_log_posterior(params, Y):
    X, obs_p, dyn_p = params
    # The observation kernel's inverse width is fixed at 1 (unit-scale latents):
    # with it free, the latent scale is not identified and the dynamics term
    # shrinks the latents until they collapse.
    obs_p = obs_p._replace(log_inverse_width=jnp.zeros_like(obs_p.log_inverse_width))
    n, d = Y.shape
    q = X.shape[1]
    # Observation GP.
    K = rbf_bias(obs_p, X, X) + (jnp.exp(obs_p.log_noise) + JITTER) * jnp.eye(n)
    L = jnp.linalg.cholesky(K)
    a = jax.scipy.linalg.cho_solve((L, True), Y)
    lp = -0.5 * jnp.sum(Y * a) - d * jnp.sum(jnp.log(jnp.diag(L))) - 0.5 * n * d * LOG_2PI
    # Dynamics GP on x_t -> x_{t+1}, plus x_1 ~ N(0, I).
    Xin, Xout = X[:-1], X[1:]
    Kx = _dynamics_kernel(dyn_p, Xin, Xin) + (DYNAMICS_NOISE + JITTER) * jnp.eye(n - 1)
    Lx = jnp.linalg.cholesky(Kx)
    ax = jax.scipy.linalg.cho_solve((Lx, True), Xout)
    lp += -0.5 * jnp.sum(Xout * ax) - q * jnp.sum(jnp.log(jnp.diag(Lx)))
    lp -= 0.5 * jnp.sum(X[0] ** 2)  # x_1 ~ N(0, I)
    # Wang et al.'s 1/θ priors on the positive parameters are flat in log θ,
    # the parameterisation used here: nothing to add.
    return -lp


def _unflatten(flat, n: int, q: int = 2):
    X = flat[: n * q].reshape(n, q)
    return X, RBFBiasParams(*flat[n * q : n * q + 4]), flat[n * q + 4 : n * q + 8]


@jax.jit
def _value_and_grad(flat, Y):
    """Objective and gradient on the flat parameter vector (one compilation per data shape)."""
    return jax.value_and_grad(lambda v: gpdm_negative_log_posterior(_unflatten(v, Y.shape[0]), Y))(flat)


def fit_gpdm(trial: Trial, config: GPDMConfig | None = None) -> TrainedGPDM:
    """Train one GPDM on the frames of ``trial``."""
    import scipy.optimize

    config = config or GPDMConfig()
    poses = np.asarray(trial.poses, dtype=np.float64)
    if poses.shape[0] < 4:
        raise DataError(f"GPDM: trial {trial.name} has {poses.shape[0]} frames; need at least 4")
    mean, sd = poses.mean(0), poses.std(0)
    sd = np.where(sd < 1e-4, 1.0, sd)
    Y = (poses - mean) / sd
    rng = np.random.default_rng(config.seed)
    X0 = pca_embed(Y, 2) + 1e-4 * rng.standard_normal((Y.shape[0], 2))
    obs0 = RBFBiasParams(*np.log([1.0, 1.0, 0.1, 1e-2]))
    dyn0 = np.log([1.0, 1.0, 0.1, 1e-2])
    with jax.enable_x64(True):
        Yj = jnp.asarray(Y)
        flat0 = np.concatenate([X0.ravel(), np.asarray(obs0), dyn0])
        history = []

        def fun(x):
            v, g = _value_and_grad(jnp.asarray(x), Yj)
            return float(v), np.asarray(g, dtype=np.float64)

        def on_iteration(intermediate_result):
            history.append(float(intermediate_result.fun))

        res = scipy.optimize.minimize(fun, np.asarray(flat0), jac=True, method="L-BFGS-B",
                                      callback=on_iteration,
                                      options={"maxiter": config.iterations})
        X, obs_p, dyn_p = jax.tree.map(lambda v: np.asarray(v, np.float64),
                                       _unflatten(jnp.asarray(res.x), Y.shape[0]))
        obs_p = obs_p._replace(log_inverse_width=np.zeros_like(obs_p.log_inverse_width))
    if not np.all(np.isfinite(res.x)):
        raise FloatingPointError(f"GPDM training on {trial.name} diverged")
    return TrainedGPDM(trial.name, np.asarray(trial.frame_numbers), poses, mean, sd, X,
                       RBFBiasParams(*obs_p), dyn_p, np.asarray(history))


class GPDMModel:
    """One GPDM per activity, as a one-node model for the samplers."""

    root = "root"
    node_names = ("root",)
    leaves = ("root",)
    levels = (("root",),)

    def __init__(self, gpdms: list[TrainedGPDM], skeleton: Skeleton, *, observation_model=None):
        self.gpdms = gpdms
        self.skeleton = skeleton
        self.layout = pose_layout(skeleton)
        self.kinematics = build_markers(skeleton)
        self.observation_model = observation_model or Markers3D()
        n_max = max(len(g.latents) for g in gpdms)
        posts = []
        with jax.enable_x64(True):
            for g in gpdms:
                Y = (g.poses - g.mean) / g.scale
                p = posterior(RBFBiasParams(*map(jnp.asarray, g.observation_kernel)), jnp.asarray(g.latents),
                              jnp.asarray(Y), g.mean, g.scale)
                pad = n_max - len(g.latents)
                p = p._replace(X=jnp.pad(p.X, ((0, pad), (0, 0)), constant_values=_PAD),
                               alpha=jnp.pad(p.alpha, ((0, pad), (0, 0))),
                               L_inv=jnp.pad(p.L_inv, ((0, pad), (0, pad))))
                posts.append(jax.tree.map(lambda v: np.asarray(v), p))
        self._post = jax.tree.map(lambda *xs: jnp.asarray(np.stack(xs)), *posts)

    @property
    def activities(self) -> tuple[str, ...]:
        return tuple(g.name for g in self.gpdms)

    @property
    def marker_names(self):
        return MARKER_NAMES

    @property
    def markers_of(self) -> dict:
        return {"root": tuple(range(len(MARKER_NAMES)))}

    def with_observation_model(self, observation_model) -> GPDMModel:
        import copy

        other = copy.copy(self)
        other.observation_model = observation_model
        return other

    def parent(self, node):
        return None

    def children(self, node):
        return ()

    def latent_dim(self, node):
        return 2

    def root_training_latents(self):
        xs = [g.latents for g in self.gpdms]
        return (jnp.asarray(np.concatenate(xs)),
                jnp.asarray(np.concatenate([np.full(len(x), a) for a, x in enumerate(xs)]), jnp.int32))

    def training_trace(self, i: int) -> dict:
        X, act = self.root_training_latents()
        return {"root": X[i], "activity": act[i]}

    def conditional(self, node, parent_latent, activity=0):
        raise ValueError("a GPDM has a single latent space: nothing below the root")

    def descend(self, trace, frontier=None):
        return dict(trace)

    def decode(self, trace):
        post = jax.tree.map(lambda v: v[trace["activity"]], self._post)
        mu, _ = predict(post, trace["root"])
        return mu

    def markers(self, pose):
        return markers(self.kinematics, self.layout.to_channels(pose))

    def log_prior(self, trace):
        return -0.5 * jnp.sum(trace["root"] ** 2) - LOG_2PI

    def particle_parameters(self, observation) -> dict:
        return self.observation_model.particle_parameters(observation)

    def log_likelihood(self, marker_positions, observation, trace=None):
        return self.observation_model.log_likelihood(marker_positions, observation, trace)

    def logdensity(self, trace, observation):
        return self.log_prior(trace) + self.log_likelihood(self.markers(self.decode(trace)), observation, trace)


# ---------------------------------------------------------------- files

def save_gpdms(path, gpdms: list[TrainedGPDM], skeleton: Skeleton) -> None:
    """The GPDMs of one baseline as one .npz (arrays + meta.json, no pickle)."""
    import json
    import os

    from .io import skeleton_to_json

    arrays = {}
    for i, g in enumerate(gpdms):
        for k in ("frame_numbers", "poses", "mean", "scale", "latents", "dynamics_kernel", "objective"):
            arrays[f"{i}/{k}"] = np.asarray(getattr(g, k))
        arrays[f"{i}/observation_kernel"] = np.asarray(g.observation_kernel, dtype=np.float64)
    meta = {"format": "hgp-ppl-gpdm", "version": 1, "names": [g.name for g in gpdms],
            "skeleton": skeleton_to_json(skeleton)}
    arrays["meta.json"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    tmp = f"{os.fspath(path)}.tmp-{os.getpid()}"
    with open(tmp, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    os.replace(tmp, path)


def load_gpdms(path) -> tuple[list[TrainedGPDM], Skeleton]:
    import json
    import zipfile

    from .errors import ParseError
    from .io import skeleton_from_json

    try:
        with np.load(path, allow_pickle=False) as z:
            files = {k: z[k] for k in z.files}
        meta = json.loads(files["meta.json"].tobytes().decode())
        if meta.get("format") != "hgp-ppl-gpdm" or meta.get("version") != 1:
            raise ParseError(str(path), None, f"not a version-1 hgp-ppl GPDM file (got {meta.get('format')} "
                                              f"version {meta.get('version')})")
        gpdms = [TrainedGPDM(name, files[f"{i}/frame_numbers"], files[f"{i}/poses"], files[f"{i}/mean"],
                             files[f"{i}/scale"], files[f"{i}/latents"],
                             RBFBiasParams(*files[f"{i}/observation_kernel"]), files[f"{i}/dynamics_kernel"],
                             files[f"{i}/objective"])
                 for i, name in enumerate(meta["names"])]
        return gpdms, skeleton_from_json(meta["skeleton"])
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as err:
        raise ParseError(str(path), None, f"not a readable hgp-ppl GPDM file ({err})") from None
