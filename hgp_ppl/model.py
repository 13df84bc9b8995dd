"""The trained H-GPLVM as a generative program of conditional Gaussian nodes.

This object is all a sampler sees.  A *trace* is a PyTree, a dict::

    {"activity": int32 (),            # which root (training activity)
     "root": (q,), "lower_body": (q,), ..., "right_arm": (q,)}   # latents

(plus ``"pelvis_offset"`` for 2D observation models).  Down the tree every
node's latent is Gaussian given its parent's (the GP predictive of the parent
node), and each leaf's pose channels are Gaussian given the leaf's latent;
:meth:`HGPLVM.decode` takes the means at the leaves.  The root prior is a
kernel density over the activity's training root latents with bandwidth
``root_bandwidth`` (the APF's Σ = 0.25 I by default), which keeps the root
near its learned cycle, as the fixed dynamics prior does in training.

Everything here is a pure JAX function of the trace: jit it, vmap it over
particles and frames.
"""

from __future__ import annotations

from functools import cached_property

import jax
import jax.numpy as jnp
import numpy as np

from .acclaim import Skeleton
from .gp import Posterior, posterior, predict
from .kernels import RBFBiasParams
from .kinematics import MARKER_NAMES, build_markers, markers
from .observation import Markers3D, Observation
from .pose import markers_moved_by, pose_layout
from .training import TrainedHGPLVM

LOG_2PI = float(np.log(2 * np.pi))
_PAD = 1e3  # padding latent far from every training point: its kernel value is 0


def _gauss_logpdf(x, mean, var):
    return -0.5 * jnp.sum((x - mean) ** 2 / var + jnp.log(var) + LOG_2PI)


class HGPLVM:
    """A trained H-GPLVM bound to a skeleton and an observation model."""

    def __init__(self, trained: TrainedHGPLVM, skeleton: Skeleton, *, observation_model=None,
                 root_bandwidth: float = 0.5):
        self.trained = trained
        self.tree = trained.tree
        self.skeleton = skeleton
        self.layout = pose_layout(skeleton)
        self.kinematics = build_markers(skeleton)
        self.observation_model = observation_model or Markers3D()
        self.root_bandwidth = float(root_bandwidth)
        tree = self.tree
        with jax.enable_x64(True):
            posts = self._posteriors(trained)
        # Posteriors were computed in float64; store them in the default dtype.
        cast = lambda t: jax.tree.map(lambda v: jnp.asarray(np.asarray(v)), t)
        self._posts = {n: cast(p) for n, p in posts.items() if n != tree.root}
        self._root_post = cast(posts[tree.root])
        self._slices = {}
        for parent in tree.inner:
            start = 0
            for c in tree.children(parent):
                q = tree.node(c).latent_dim
                self._slices[c] = (start, start + q)
                start += q
        n_max = max(len(x) for x in trained.root_latents)
        q = tree.node(tree.root).latent_dim
        self._root_X = self._root_post.X  # (activities, n_max, q), padded far away
        self._root_mask = jnp.asarray(np.stack([np.arange(n_max) < len(x) for x in trained.root_latents]),
                                      dtype=self._root_X.dtype)
        self._root_count = jnp.asarray([len(x) for x in trained.root_latents], self._root_X.dtype)
        self._q_root = q

    def with_observation_model(self, observation_model) -> HGPLVM:
        """The same trained model with another observation model (shares arrays)."""
        import copy

        other = copy.copy(self)
        other.observation_model = observation_model
        return other

    # ------------------------------------------------------------ files

    def save(self, path, extra: dict | None = None) -> None:
        from .io import save_model

        save_model(path, self.trained, self.skeleton, extra)

    @classmethod
    def load(cls, path, **kwargs) -> HGPLVM:
        from .io import load_model

        trained, skeleton, _ = load_model(path)
        return cls(trained, skeleton, **kwargs)

    # ------------------------------------------------------------ building

    def _posteriors(self, tr: TrainedHGPLVM) -> dict:
        tree, out = self.tree, {}
        for name in tree.names:
            if name == tree.root:
                continue
            X = jnp.asarray(tr.latents[name])
            if tree.is_leaf(name):
                Y = (tr.poses[:, tr.leaf_channels[name]] - tr.leaf_mean[name]) / tr.leaf_scale[name]
                out[name] = posterior(_params(tr.kernels[name]), X, jnp.asarray(Y),
                                      tr.leaf_mean[name], tr.leaf_scale[name])
            else:
                Y = np.concatenate([tr.latents[c] for c in tree.children(name)], axis=1)
                mu = Y.mean(0)
                out[name] = posterior(_params(tr.kernels[name]), X, jnp.asarray(Y - mu), mu, 1.0)
        Yroot = np.concatenate([tr.latents[c] for c in tree.children(tree.root)], axis=1)
        n_max = max(len(x) for x in tr.root_latents)
        roots = []
        for a, act in enumerate(tr.activities):
            lo, hi = act.rows
            Y, X = Yroot[lo:hi], tr.root_latents[a]
            mu = Y.mean(0)
            p = posterior(_params(tr.root_kernels[a]), jnp.asarray(X), jnp.asarray(Y - mu), mu, 1.0)
            pad = n_max - len(X)
            # Padded training points sit far away (kernel 0) with zero weight.
            p = p._replace(
                X=jnp.pad(p.X, ((0, pad), (0, 0)), constant_values=_PAD),
                alpha=jnp.pad(p.alpha, ((0, pad), (0, 0))),
                L_inv=jnp.pad(p.L_inv, ((0, pad), (0, pad))),
            )
            roots.append(p)
        out[tree.root] = jax.tree.map(lambda *xs: jnp.stack(xs), *roots)
        return out

    # ------------------------------------------------------------ structure

    @property
    def node_names(self) -> tuple[str, ...]:
        return self.tree.names

    @property
    def root(self) -> str:
        return self.tree.root

    @property
    def leaves(self) -> tuple[str, ...]:
        return self.tree.leaves

    def parent(self, node: str) -> str | None:
        return self.tree.parent(node)

    def children(self, node: str) -> tuple[str, ...]:
        return self.tree.children(node)

    @property
    def levels(self) -> tuple[tuple[str, ...], ...]:
        """Nodes by depth: ``levels[0] == ("root",)``."""
        return tuple(self.tree.level(d) for d in range(self.tree.num_levels))

    def latent_dim(self, node: str) -> int:
        return self.tree.node(node).latent_dim

    @property
    def activities(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.trained.activities)

    @property
    def marker_names(self) -> tuple[str, ...]:
        return MARKER_NAMES

    @cached_property
    def markers_of(self) -> dict[str, tuple[int, ...]]:
        """For each node, the indices of the markers its subtree moves."""
        by_leaf = markers_moved_by(self.tree.leaf_bones(), self.skeleton)
        out = {}
        for node in self.tree.names:
            names = set().union(*(by_leaf[leaf] for leaf in self.tree.leaves_below(node)))
            out[node] = tuple(i for i, m in enumerate(MARKER_NAMES) if m in names)
        return out

    def root_training_latents(self):
        """All activities' training root latents (M, q) and their activity ids (M,)."""
        xs = self.trained.root_latents
        return (jnp.asarray(np.concatenate(xs)),
                jnp.asarray(np.concatenate([np.full(len(x), a) for a, x in enumerate(xs)]), jnp.int32))

    # ------------------------------------------------------------ conditionals

    def conditional(self, node: str, parent_latent, activity=0):
        """Gaussian over ``node``'s latent given its parent's: (mean (q,), var (q,))."""
        parent = self.tree.parent(node)
        if parent is None:
            raise ValueError("the root has no parent: use log_root_prior or root_training_latents")
        lo, hi = self._slices[node]
        x = jnp.asarray(parent_latent)
        if parent != self.tree.root:
            mu, var = predict(self._posts[parent], x)
            return mu[lo:hi], var[lo:hi]
        # Predict under every root and pick the activity's answer: with the
        # activity batched (one per particle), gathering a few outputs is far
        # cheaper than gathering each particle's copy of a root posterior.
        preds = [predict(self._root_posterior(a), x) for a in range(len(self.trained.activities))]
        mu = jnp.stack([p[0] for p in preds])[activity]
        var = jnp.stack([p[1] for p in preds])[activity]
        return mu[lo:hi], var[lo:hi]

    def pose_conditional(self, leaf: str, latent):
        """Gaussian over ``leaf``'s pose channels (degrees) given its latent."""
        return predict(self._posts[leaf], jnp.asarray(latent))

    def _root_posterior(self, activity) -> Posterior:
        return jax.tree.map(lambda v: v[activity], self._root_post)

    def log_root_prior(self, latent, activity):
        """Kernel density over the activity's training root latents."""
        X, mask, n = self._root_X[activity], self._root_mask[activity], self._root_count[activity]
        h2 = self.root_bandwidth**2
        lp = -0.5 * jnp.sum((latent - X) ** 2, -1) / h2 - 0.5 * self._q_root * (LOG_2PI + jnp.log(h2))
        return jax.scipy.special.logsumexp(jnp.where(mask > 0, lp, -jnp.inf)) - jnp.log(n)

    # ------------------------------------------------------------ traces

    def empty_trace(self, activity=0) -> dict:
        t = {n: jnp.zeros(self.latent_dim(n)) for n in self.tree.names}
        t["activity"] = jnp.asarray(activity, jnp.int32)
        return t

    def training_trace(self, i: int) -> dict:
        """The learned latents of training frame ``i`` (row of the stacked data)."""
        tr = self.trained
        a = next(k for k, act in enumerate(tr.activities) if act.rows[0] <= i < act.rows[1])
        t = {n: jnp.asarray(tr.latents[n][i]) for n in self.tree.names if n != self.tree.root}
        t[self.tree.root] = jnp.asarray(tr.root_latents[a][i - tr.activities[a].rows[0]])
        t["activity"] = jnp.asarray(a, jnp.int32)
        return t

    def descend(self, trace: dict, frontier=None) -> dict:
        """Replace every node strictly below ``frontier`` (default: the root) by
        the conditional mean given its parent, top-down."""
        frontier = {self.tree.root} if frontier is None else set(frontier)
        below = set()
        for f in frontier:
            below |= set(self.tree.subtree(f)) - {f}
        out = dict(trace)
        for node in self.tree.names:
            if node in below and node not in frontier:
                out[node] = self.conditional(node, out[self.tree.parent(node)], trace["activity"])[0]
        return out

    def sample(self, key, activity=0, *, from_node: str | None = None, trace: dict | None = None) -> dict:
        """Ancestral sample.  From the root (default): the root latent from its
        prior, then every node from its conditional.  With ``from_node`` and a
        ``trace``, only the nodes below ``from_node`` are redrawn."""
        tree = self.tree
        out = dict(trace) if trace is not None else self.empty_trace(activity)
        start = from_node or tree.root
        if from_node is None:
            key, k1, k2 = jax.random.split(key, 3)
            X, n = self._root_X[out["activity"]], self._root_count[out["activity"]]
            i = jax.random.randint(k1, (), 0, n.astype(jnp.int32))
            out[tree.root] = X[i] + self.root_bandwidth * jax.random.normal(k2, (self._q_root,))
        for node in tree.subtree(start)[1:]:
            key, sub = jax.random.split(key)
            mu, var = self.conditional(node, out[tree.parent(node)], out["activity"])
            out[node] = mu + jnp.sqrt(var) * jax.random.normal(sub, mu.shape)
        return out

    def decode(self, trace: dict):
        """Latents -> 50-D pose (degrees): each leaf's conditional mean."""
        pose = jnp.zeros(self.layout.dim)
        for leaf in self.tree.leaves:
            mu, _ = self.pose_conditional(leaf, trace[leaf])
            pose = pose.at[np.asarray(self.trained.leaf_channels[leaf])].set(mu)
        return pose

    def training_markers(self):
        """Markers (N, 15, 3) of the training poses, the reference for reconstruction."""
        return jax.vmap(self.markers)(jnp.asarray(self.trained.poses))

    def reconstruction_error_mm(self):
        """Per training frame: marker error of decoding its own learned latents."""
        from .metrics import marker_error_mm

        n = self.trained.poses.shape[0]
        traces = jax.tree.map(lambda *xs: jnp.stack(xs), *[self.training_trace(i) for i in range(n)])
        rec = jax.jit(jax.vmap(lambda t: self.markers(self.decode(t))))(traces)
        return marker_error_mm(rec, self.training_markers())

    def markers(self, pose):
        """The shared kinematics: pose (50,) -> 15 markers (15, 3) in mm, zero root."""
        return markers(self.kinematics, self.layout.to_channels(pose))

    # ------------------------------------------------------------ densities

    def log_prior(self, trace: dict):
        """log p(root) + Σ_nodes log N(node latent | conditional given parent)."""
        a = trace["activity"]
        total = self.log_root_prior(trace[self.tree.root], a)
        for node in self.tree.names[1:]:
            mu, var = self.conditional(node, trace[self.tree.parent(node)], a)
            total = total + _gauss_logpdf(trace[node], mu, var)
        return total

    def particle_parameters(self, observation) -> dict:
        """Extra per-particle parameters the observation model asks for."""
        return self.observation_model.particle_parameters(observation)

    def log_likelihood(self, marker_positions, observation: Observation, trace=None):
        return self.observation_model.log_likelihood(marker_positions, observation, trace)

    def trace_log_likelihood(self, trace: dict, observation: Observation):
        """log p(observation | trace): decode, kinematics, observation model."""
        return self.log_likelihood(self.markers(self.decode(trace)), observation, trace)

    def logdensity(self, trace: dict, observation: Observation):
        """The one log-density every sampler uses: log_prior + log_likelihood."""
        return self.log_prior(trace) + self.trace_log_likelihood(trace, observation)


def _params(k) -> RBFBiasParams:
    return RBFBiasParams(*(jnp.asarray(v) for v in k))
