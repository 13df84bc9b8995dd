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

:class:`GPDMModel` speaks the sampler interfaces (``samplers.base.Target``, ``Hierarchy``)
as a tree with one node: a particle holds an activity and a latent point of that
activity's GPDM, its pose is the observation GP's mean there.  So the APF
over the union of the GPDMs' latent spaces is the very same APF code, with
nothing to back off to.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .acclaim import Skeleton
from .data import Trial
from .errors import DataError
from .gp import JITTER, LOG_2PI, posterior, predict, stack_posteriors
from .kernels import RBFBiasParams, rbf
from .kinematics import MARKER_NAMES, build_markers
from .observation import Markers3D
from .optimise import minimise
from .pose import pose_layout
from .pytree_model import ComponentTarget, PyTreeModel
from .state import GPDMConfig, TrainedGPDM
from .training import gaussian_columns_log_density, gp_log_marginal_likelihood, pca_embed

DYNAMICS_NOISE = 1e-2  # fixed white noise of the dynamics GP (latents have unit scale)


def _dynamics_kernel(log_p, X1, X2):
    rbf_part = rbf(X1, X2, log_p[0], log_p[1])
    return rbf_part + jnp.exp(log_p[2]) * X1 @ X2.T


def gpdm_negative_log_posterior(params, Y):
    """The GPDM objective to minimise for poses ``Y`` (N, D): minus the log
    posterior of ``params = (X (N, q) latents, observation kernel, dynamics
    kernel)``: the observation GP's marginal likelihood (inverse width fixed at 1),
    the dynamics GP on x_t -> x_{t+1}, and x_1 ~ N(0, I)."""
    X, obs_p, dyn_p = params
    # The observation kernel's inverse width is fixed at 1 (unit-scale latents):
    # with it free, the latent scale is not identified and the dynamics term
    # shrinks the latents until they collapse.
    obs_p = obs_p._replace(log_inverse_width=jnp.zeros_like(obs_p.log_inverse_width))
    n = Y.shape[0]
    lp = gp_log_marginal_likelihood(obs_p, X, Y)  # observation GP
    # Dynamics GP on x_t -> x_{t+1} (without its constant), plus x_1 ~ N(0, I).
    Xin, Xout = X[:-1], X[1:]
    Kx = _dynamics_kernel(dyn_p, Xin, Xin) + (DYNAMICS_NOISE + JITTER) * jnp.eye(n - 1)
    lp += gaussian_columns_log_density(Kx, Xout)
    lp -= 0.5 * jnp.sum(X[0] ** 2)  # x_1 ~ N(0, I)
    # Wang et al.'s 1/θ priors on the positive parameters are flat in log θ,
    # the parameterisation used here: nothing to add.
    return -lp


def _unflatten(flat, n: int, q: int = 2):
    X = flat[: n * q].reshape(n, q)
    return X, RBFBiasParams(*flat[n * q : n * q + 4]), flat[n * q + 4 : n * q + 8]


def _value_and_grad(flat, Y):
    """Objective and gradient on the flat parameter vector (compiled inside the
    optimiser, once per data shape: activities of equal length share it)."""
    return jax.value_and_grad(lambda v: gpdm_negative_log_posterior(_unflatten(v, Y.shape[0]), Y))(flat)


def fit_gpdm(trial: Trial, config: GPDMConfig | None = None, *, progress=False) -> TrainedGPDM:
    """Train one GPDM on the frames of ``trial``; ``progress``: False, True or a
    stage label (:mod:`hgp_ppl.progress`)."""
    from .progress import stage_label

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
    flat0 = np.concatenate([X0.ravel(), np.asarray(obs0), dyn0])
    # Only the iteration limit is set: the GPDM trains with SciPy's default
    # L-BFGS-B tolerances and memory, as it did when SciPy ran it.
    enabled, label = stage_label(progress, f"train GPDM ({trial.name})")
    result = minimise(_value_and_grad, flat0, args=(Y,), iterations=config.iterations, progress=enabled,
                      desc=label, name_for_errors=f"GPDM training on {trial.name}")
    n = Y.shape[0]
    X = result.x[: 2 * n].reshape(n, 2)
    obs_p = RBFBiasParams(*result.x[2 * n : 2 * n + 4])._replace(log_inverse_width=np.float64(0.0))
    dyn_p = result.x[2 * n + 4 : 2 * n + 8]
    return TrainedGPDM(trial.name, np.asarray(trial.frame_numbers), poses, mean, sd, X, obs_p, dyn_p,
                       result.history, stats=result.stats)


@jax.tree_util.register_pytree_node_class
class GPDMModel(PyTreeModel):
    """One GPDM per activity: a mixture target plus a one-node hierarchy.

    A position is ``{"root": (2,)}`` (plus the observation model's free
    parameters); component a (an activity) decodes it with a's observation
    GP, and its prior is N(0, I), the GPDM's prior on a trajectory's first
    point.  Only the components decode: the mixture's own ``decode`` and
    ``log_likelihood`` need the activity and refuse.  A PyTree like
    :class:`~hgp_ppl.model.HGPLVM` (the training record is host-side only).
    """

    _LEAVES = ("posterior", "root_latents_all", "root_activity_all", "kinematics", "observation_model")
    _STATIC = ("kinematic_index", "num_kinematic_channels", "pose_dim")
    _HOST = ("_gpdms", "_skeleton", "_layout")
    nodes = ("root",)
    node_names = nodes
    root = "root"
    leaves = ("root",)
    levels = (("root",),)

    def __init__(self, gpdms: list[TrainedGPDM], skeleton: Skeleton, *, observation_model=None):
        self._gpdms, self._skeleton = gpdms, skeleton
        self._layout = layout = pose_layout(skeleton)
        self.kinematics = build_markers(skeleton)
        self.observation_model = observation_model or Markers3D()
        posts = []
        with jax.enable_x64(True):
            for g in gpdms:
                Y = (g.poses - g.mean) / g.scale
                posts.append(posterior(RBFBiasParams(*map(jnp.asarray, g.observation_kernel)),
                                       jnp.asarray(g.latents), jnp.asarray(Y), g.mean, g.scale))
            stacked = jax.tree.map(np.asarray, stack_posteriors(posts))
        self.posterior = jax.tree.map(jnp.asarray, stacked)
        xs = [g.latents for g in gpdms]
        self.root_latents_all = jnp.asarray(np.concatenate(xs))
        self.root_activity_all = jnp.asarray(np.concatenate([np.full(len(x), a) for a, x in enumerate(xs)]),
                                             jnp.int32)
        self.kinematic_index = tuple(layout.kinematic_index)
        self.num_kinematic_channels = int(layout.num_kinematic_channels)
        self.pose_dim = int(layout.dim)

    @property
    def gpdms(self) -> list[TrainedGPDM]:
        """The trained GPDMs, one per activity: host side only."""
        return self._host(self._gpdms, "training record")

    @property
    def activities(self) -> tuple[str, ...]:
        """The activity names, one per mixture component."""
        return tuple(g.name for g in self.gpdms)

    @property
    def num_components(self) -> int:
        """The number of activities (one GPDM each)."""
        return int(self.posterior.X.shape[0])

    @property
    def marker_names(self):
        """The names of the 15 markers."""
        return MARKER_NAMES

    @property
    def markers_of(self) -> dict:
        """The markers each node moves: the one node, ``root``, moves all 15."""
        return {"root": tuple(range(len(MARKER_NAMES)))}

    @property
    def free_parameters(self) -> dict:
        """The observation model's free parameters: ``{name: dispersion sd}``."""
        return dict(self.observation_model.free_parameters)

    # ------------------------------------------------------------ hierarchy (one node)

    def parent(self, node):
        """``None``: the one node is the root."""
        return None  # noqa: RET501 (the Hierarchy interface's answer, spelled out)

    def children(self, node):
        """``()``: the one node has no children."""
        return ()

    def latent_dim(self, node):
        """The latent dimension q of the GPDMs (the root's)."""
        return int(self.root_latents_all.shape[1])

    def conditional(self, node, parent_latent, component=0):
        """Refuses (:class:`ValueError`): a GPDM has no node below the root."""
        raise ValueError("a GPDM has a single latent space: nothing below the root")

    def walk(self, positions, components, visit, carry=None, *, batched: bool = False):
        """Nothing to walk below the root: ``(dict(positions), carry)``."""
        return dict(positions), carry

    def searchable(self, observation) -> dict:
        """``{"root": True}``: nothing to back off to."""
        return {"root": jnp.asarray(True)}

    def sample_roots(self, rng_key, num: int, sd):
        """``num`` latent points picked uniformly from every activity's training
        trajectory, plus N(0, sd² I), and their activities."""
        k_pick, k_noise = jax.random.split(rng_key)
        X = self.root_latents_all
        i = jax.random.randint(k_pick, (num,), 0, X.shape[0])
        return X[i] + sd * jax.random.normal(k_noise, (num, X.shape[1])), self.root_activity_all[i]

    # ------------------------------------------------------------ target

    def component(self, activity) -> GPDMActivity:
        """The target given ``activity`` (may be traced): a :class:`GPDMActivity`."""
        return GPDMActivity(self, jnp.asarray(activity, jnp.int32))

    def sample_prior(self, rng_key) -> dict:
        """One prior draw: ``{"root": N(0, I) (q,)}`` plus the observation model's
        free parameters (the same for every activity)."""
        k_root, k_free = jax.random.split(rng_key)
        return {"root": jax.random.normal(k_root, (self.latent_dim("root"),)),
                **self.observation_model.sample_prior(k_free)}

    def log_prior(self, position):
        """N(0, I) on the latent point (every activity's), and the free parameters' prior."""
        return -0.5 * jnp.sum(position["root"] ** 2) - LOG_2PI + self.observation_model.log_prior(position)

    def decode(self, position):
        """Refuses (:class:`TypeError`): only a component decodes (``model.component(a).decode``)."""
        raise TypeError("a GPDM position decodes only given its activity: use model.component(a).decode")

    def log_likelihood(self, position, observation):
        """Refuses (:class:`TypeError`): only a component has a likelihood."""
        raise TypeError("a GPDM position decodes only given its activity: use model.component(a).log_likelihood")

    def decode_given(self, position, activity):
        """The pose (50,) in degrees of ``position``'s root latent under
        ``activity``'s observation GP: its predictive mean."""
        post = jax.tree.map(lambda v: v[activity], self.posterior)
        mu, _ = predict(post, position["root"])
        return mu



@jax.tree_util.register_pytree_node_class
class GPDMActivity(ComponentTarget):
    """The GPDM baseline given one activity: a plain target."""

    def sample_prior(self, rng_key):
        """One prior draw: the model's (the prior does not depend on the activity)."""
        return self.model.sample_prior(rng_key)

    def log_prior(self, position):
        """The model's log prior of ``position``."""
        return self.model.log_prior(position)

    def decode(self, position):
        """The pose (50,) in degrees: the activity's observation GP's mean at the root latent."""
        return self.model.decode_given(position, self.activity)

    def log_likelihood(self, position, observation):
        """The observation model's log-likelihood of ``observation`` given the
        markers of the decoded pose (and ``position``'s free parameters)."""
        m = self.model
        return m.observation_model.log_likelihood(m.markers(self.decode(position)), observation, position)


# ---------------------------------------------------------------- files

#: The GPDM file's format name and version (its ``meta.json``).
GPDM_FORMAT, GPDM_VERSION = "hgp-ppl-gpdm", 1


def _check_gpdms(gpdms: list[TrainedGPDM], skeleton: Skeleton) -> None:
    """Raise :class:`hgp_ppl.io.Bad` unless ``gpdms`` are consistent, finite
    GPDMs on ``skeleton`` (shapes, finite values, scales and log-parameters in
    range, as :func:`hgp_ppl.io.check_trained` checks an H-GPLVM)."""
    from .io import LOG_PARAM_RANGE, MAX_ACTIVITIES, SCALE_RANGE, Bad, _int_array, _real_array, check_skeleton

    P = check_skeleton(skeleton).dim
    if not 1 <= len(gpdms) <= MAX_ACTIVITIES:
        raise Bad(f"{len(gpdms)} GPDMs, expected 1 to {MAX_ACTIVITIES}")
    q = None
    for i, g in enumerate(gpdms):
        if not isinstance(g.name, str):
            raise Bad(f"GPDM {i} has name {g.name!r}, expected a string")
        n = np.shape(g.poses)[0] if np.ndim(g.poses) == 2 else None
        _real_array(g.poses, f"{i}/poses", (n, P), what=f" ({P} channels of the skeleton's pose vector)")
        if not n:
            raise Bad(f"{i}/poses has no frames")
        if q is None:
            q = np.shape(g.latents)[1] if np.ndim(g.latents) == 2 else None
        _real_array(g.latents, f"{i}/latents", (n, q), what=" (one latent point per frame, the same latent "
                    "dimension in every GPDM)")
        _real_array(g.mean, f"{i}/mean", (P,))
        _real_array(g.scale, f"{i}/scale", (P,), *SCALE_RANGE)
        _real_array(g.observation_kernel, f"{i}/observation_kernel", (4,), *LOG_PARAM_RANGE)
        _real_array(g.dynamics_kernel, f"{i}/dynamics_kernel", (4,), *LOG_PARAM_RANGE)
        _real_array(g.objective, f"{i}/objective", (None,), -np.inf, np.inf)
        frames = _int_array(g.frame_numbers, f"{i}/frame_numbers")
        if frames.shape != (n,):
            raise Bad(f"{i}/frame_numbers has {frames.shape[0]} entries, expected {n}")
    if not q:
        raise Bad("the GPDMs have no latent dimensions")


def save_gpdms(path, gpdms: list[TrainedGPDM], skeleton: Skeleton) -> None:
    """The GPDMs of one baseline as one .npz (arrays + meta.json, no pickle),
    written atomically; GPDMs that :func:`load_gpdms` would refuse (a NaN, a
    shape mismatch) raise :class:`~hgp_ppl.errors.DataError` instead."""
    import os

    from .files import atomic_write, dumps_json
    from .io import Bad, skeleton_to_json

    try:
        _check_gpdms(gpdms, skeleton)
    except Bad as err:
        raise DataError(f"{os.fspath(path)}: GPDMs not written: {err}") from None
    arrays = {}
    for i, g in enumerate(gpdms):
        for k in ("frame_numbers", "poses", "mean", "scale", "latents", "dynamics_kernel", "objective"):
            arrays[f"{i}/{k}"] = np.asarray(getattr(g, k))
        arrays[f"{i}/observation_kernel"] = np.asarray(g.observation_kernel, dtype=np.float64)
    meta = {"format": GPDM_FORMAT, "version": GPDM_VERSION, "names": [g.name for g in gpdms],
            "skeleton": skeleton_to_json(skeleton)}
    text = dumps_json(meta, path, indent=None, what="the GPDM file's meta.json")
    arrays["meta.json"] = np.frombuffer(text.encode(), dtype=np.uint8)
    with atomic_write(path, "wb") as fh:
        np.savez_compressed(fh, **arrays)


def load_gpdms(path) -> tuple[list[TrainedGPDM], Skeleton]:
    """Read a file of :func:`save_gpdms`: (the GPDMs, their skeleton).

    Read as :func:`hgp_ppl.io.load_model` reads a model (meta.json first, only
    the entries it names, each size-checked before reading); anything but
    consistent, finite GPDMs raises :class:`~hgp_ppl.errors.ParseError`."""
    from .io import MAX_ACTIVITIES, Archive, Bad, check_skeleton, json_field, json_value, skeleton_from_json

    with Archive(path, what="hgp-ppl GPDM file") as z:
        meta = z.meta(GPDM_FORMAT, GPDM_VERSION)
        try:
            names = json_field(meta, "names", list, "meta.json")
            if not 1 <= len(names) <= MAX_ACTIVITIES:
                raise Bad(f"meta.json.names has {len(names)} entries, expected 1 to {MAX_ACTIVITIES}")
            for i, name in enumerate(names):
                json_value(name, str, f"meta.json.names[{i}]")
            skeleton = skeleton_from_json(meta.get("skeleton"))
            P = check_skeleton(skeleton).dim
        except Bad as err:
            raise z.fail(str(err)) from None
        gpdms = []
        for i, name in enumerate(names):
            poses = z.array(f"{i}/poses", (None, P), "float")
            n = poses.shape[0]
            latents = z.array(f"{i}/latents", (n, None), "float")
            gpdms.append(TrainedGPDM(
                name, z.array(f"{i}/frame_numbers", (n,), "int"), poses, z.array(f"{i}/mean", (P,), "float"),
                z.array(f"{i}/scale", (P,), "float"), latents,
                RBFBiasParams(*z.array(f"{i}/observation_kernel", (4,), "float")),
                z.array(f"{i}/dynamics_kernel", (4,), "float"), z.array(f"{i}/objective", (None,), "float")))
        try:
            _check_gpdms(gpdms, skeleton)
        except Bad as err:
            raise z.fail(str(err)) from None
    return gpdms, skeleton
