"""The trained H-GPLVM as a generative program of conditional Gaussian nodes.

A *position* is a dict of every node's latent point::

    {"root": (q,), "lower_body": (q,), ..., "right_arm": (q,)}

plus the observation model's free parameters (the 2D model's
``"pelvis_offset"``).  Down the tree every node's latent is Gaussian given its
parent's (the parent node's GP predictive), and each leaf's pose channels are
Gaussian given the leaf's latent; :meth:`HGPLVM.decode` takes the means at the
leaves.  The root prior of activity a is a kernel density over a's training
root latents with bandwidth ``root_bandwidth`` (0.5, the APF's Σ = 0.25 I),
which keeps the root near its learned cycle as the fixed dynamics prior does
in training.

:class:`HGPLVM` speaks both interfaces of :mod:`samplers.base`:

- as a **target** it is the equal-weight mixture over activities
  (``log_prior`` marginalises the activity); ``component(a)`` is the target
  given activity a (an :class:`ActivityTarget`), which generic samplers use;
- as a **hierarchy** it offers the tree, the conditionals, root draws, one
  top-down :meth:`HGPLVM.walk` (from which :meth:`sample`, :meth:`log_prior`
  and :meth:`descend` are derived too) and the nodes a search may descend
  below for an observation (:meth:`searchable`).

Both are registered PyTrees: arrays are leaves, the tree and sizes static, so
a model is passed *into* jitted functions and one compilation serves every
model of the same shapes.  The host-side record of training
(:attr:`HGPLVM.trained`, the skeleton and pose layout) is not part of the
PyTree: a model rebuilt from its leaves (inside ``jit``) has none.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from .acclaim import Skeleton
from .arrays import to_device
from .gp import PAD, Posterior, posterior, predict, predict_mean, stack_posteriors
from .kernels import RBFBiasParams
from .kinematics import MARKER_NAMES, build_markers
from .observation import Markers3D, Observation
from .pose import markers_moved_by, pose_layout
from .pytree_model import PyTreeModel, TreeComponentTarget
from .sparse import sparse_posterior
from .state import TrainedHGPLVM

LOG_2PI = float(np.log(2 * np.pi))


def _gauss_logpdf(x, mean, var):
    return -0.5 * jnp.sum((x - mean) ** 2 / var + jnp.log(var) + LOG_2PI)


def _params(k) -> RBFBiasParams:
    return RBFBiasParams(*to_device(tuple(k)))


def node_posteriors(tr: TrainedHGPLVM) -> tuple[dict, Posterior]:
    """Every non-root node's GP posterior, and the roots' posteriors stacked
    (one per activity, padded to the longest), in float64.  A sparse node's
    posterior is over its inducing inputs (:func:`hgp_ppl.sparse.sparse_posterior`)."""
    tree, nodes = tr.tree, {}
    for name in tree.names:
        if name == tree.root:
            continue
        X = tr.latents[name]
        if tree.is_leaf(name):
            Y = (tr.poses[:, tr.leaf_channels[name]] - tr.leaf_mean[name]) / tr.leaf_scale[name]
            nodes[name] = (_params(tr.kernels[name]), X, Y, tr.leaf_mean[name], tr.leaf_scale[name])
        else:
            Y = np.concatenate([tr.latents[c] for c in tree.children(name)], axis=1)
            mu = Y.mean(0)
            nodes[name] = (_params(tr.kernels[name]), X, Y - mu, mu, np.ones(Y.shape[1]))
    Yroot = np.concatenate([tr.latents[c] for c in tree.children(tree.root)], axis=1)
    roots = []
    for a, act in enumerate(tr.activities):
        lo, hi = act.rows
        Y, X = Yroot[lo:hi], tr.root_latents[a]
        mu = Y.mean(0)
        roots.append((_params(tr.root_kernels[a]), X, Y - mu, mu, np.ones(Y.shape[1])))
    inducing = {n: np.asarray(z) for n, z in tr.inducing.items()}
    inducing.update({f"root/{a}": np.asarray(z) for a, z in tr.root_inducing.items()})
    return _posteriors(nodes, {f"root/{a}": r for a, r in enumerate(roots)}, inducing, tr.config.approximation)


@functools.partial(jax.jit, static_argnums=3)  # every node in one compiled call: per node, each call was traced,
def _posteriors(nodes: dict, roots: dict, inducing: dict, approximation: str):  # lowered and looked up
    def post(n, params, X, Y, mean, scale):
        if n in inducing:
            return sparse_posterior(params, inducing[n], X, Y, mean, scale, approximation)
        return posterior(params, X, Y, mean, scale)

    return ({n: post(n, *args) for n, args in nodes.items()},
            stack_posteriors([post(f"root/{a}", *roots[f"root/{a}"]) for a in range(len(roots))]))


@jax.tree_util.register_pytree_node_class
class HGPLVM(PyTreeModel):
    """A trained H-GPLVM bound to a skeleton and an observation model."""

    _LEAVES = ("posteriors", "root_posterior", "root_mask", "root_count", "root_latents_all",
               "root_activity_all", "root_kde", "node_latents", "kinematics", "observation_model", "root_bandwidth")
    _STATIC = ("tree", "leaf_channels", "slices", "node_markers", "kinematic_index", "num_kinematic_channels",
               "pose_dim", "root_sizes")
    _HOST = ("_trained", "_skeleton", "_layout")

    def __init__(self, trained: TrainedHGPLVM, skeleton: Skeleton, *, observation_model=None,
                 root_bandwidth: float = 0.5):
        tree = trained.tree
        self._trained, self._skeleton = trained, skeleton
        self._layout = layout = pose_layout(skeleton)
        with jax.enable_x64(True):
            posts, root_post = node_posteriors(trained)
        # Posteriors were computed in float64; store them in the default dtype
        # (converted on the host: see hgp_ppl.arrays).
        cast = lambda t: to_device(jax.tree.map(np.asarray, t))
        self.posteriors = {n: cast(p) for n, p in posts.items()}
        self.root_posterior = cast(root_post)
        # Every non-root node's training latents (N, q): the kernel densities of
        # back-off and refinement sit on them.  For a full GP they are its
        # posterior's inputs; a sparse node's posterior holds its inducing inputs.
        self.node_latents = {n: self.posteriors[n].X if n not in trained.inducing
                             else to_device(np.asarray(trained.latents[n])) for n in self.posteriors}
        n_max = max(len(x) for x in trained.root_latents)
        dtype = self.root_posterior.X.dtype
        # The roots' kernel densities sit on their training latents, padded to the longest activity
        # (a full root's posterior inputs; a sparse root's posterior holds its inducing inputs).
        self.root_kde = to_device(np.stack([np.pad(x, ((0, n_max - len(x)), (0, 0)), constant_values=PAD)
                                            for x in trained.root_latents]), dtype)
        self.root_mask = to_device(np.stack([np.arange(n_max) < len(x) for x in trained.root_latents]), dtype)
        self.root_count = to_device(np.asarray([len(x) for x in trained.root_latents]), dtype)
        self.root_sizes = tuple(len(x) for x in trained.root_latents)
        xs = trained.root_latents
        self.root_latents_all = to_device(np.concatenate(xs))
        self.root_activity_all = to_device(np.concatenate([np.full(len(x), a) for a, x in enumerate(xs)]),
                                             jnp.int32)
        self.kinematics = build_markers(skeleton)
        self.observation_model = observation_model or Markers3D()
        self.root_bandwidth = float(root_bandwidth)
        # Static structure.
        self.tree = tree
        self.leaf_channels = tuple((leaf, tuple(int(i) for i in trained.leaf_channels[leaf]))
                                   for leaf in tree.leaves)
        slices = []
        for parent in tree.inner:
            start = 0
            for c in tree.children(parent):
                q = tree.node(c).latent_dim
                slices.append((c, (start, start + q)))
                start += q
        self.slices = tuple(slices)
        by_leaf = markers_moved_by(tree.leaf_bones(), skeleton)
        node_markers = []
        for node in tree.names:
            names = set().union(*(by_leaf[leaf] for leaf in tree.leaves_below(node)))
            node_markers.append((node, tuple(i for i, m in enumerate(MARKER_NAMES) if m in names)))
        self.node_markers = tuple(node_markers)
        self.kinematic_index = tuple(layout.kinematic_index)
        self.num_kinematic_channels = int(layout.num_kinematic_channels)
        self.pose_dim = int(layout.dim)

    # ------------------------------------------------------------ PyTree

    @property
    def trained(self) -> TrainedHGPLVM:
        """The training record (latents, kernels, poses, activities): host side only."""
        return self._host(self._trained, "training record")

    # ------------------------------------------------------------ files

    def save(self, path, extra: dict | None = None) -> None:
        """Write the model (training record, skeleton and the caller's ``extra`` metadata) to
        ``path`` (.npz), atomically: :func:`~hgp_ppl.io.save_model`."""
        from .io import save_model

        save_model(path, self.trained, self.skeleton, extra)

    @classmethod
    def load(cls, path, **kwargs) -> HGPLVM:
        """The model saved at ``path`` (:meth:`save`); ``kwargs`` go to the constructor
        (e.g. ``observation_model``)."""
        from .io import load_model

        trained, skeleton, _ = load_model(path)
        return cls(trained, skeleton, **kwargs)

    # ------------------------------------------------------------ structure (Hierarchy)

    @property
    def nodes(self) -> tuple[str, ...]:
        """Every node's name, top-down, the root first."""
        return self.tree.names

    node_names = nodes

    @property
    def root(self) -> str:
        """The root's name."""
        return self.tree.root

    @property
    def leaves(self) -> tuple[str, ...]:
        """The leaves' names, in tree order."""
        return self.tree.leaves

    def parent(self, node: str) -> str | None:
        """The parent of ``node`` (None for the root)."""
        return self.tree.parent(node)

    def children(self, node: str) -> tuple[str, ...]:
        """The children of ``node``, in tree order (``()`` for a leaf)."""
        return self.tree.children(node)

    @property
    def levels(self) -> tuple[tuple[str, ...], ...]:
        """Nodes by depth: ``levels[0] == ("root",)``."""
        return tuple(self.tree.level(d) for d in range(self.tree.num_levels))

    def latent_dim(self, node: str) -> int:
        """The dimension q of ``node``'s latent space."""
        return self.tree.node(node).latent_dim

    @property
    def num_components(self) -> int:
        """How many activities (roots) the model has."""
        return int(self.root_count.shape[0])

    @property
    def activities(self) -> tuple[str, ...]:
        """The training activities' names, one per mixture component."""
        return tuple(a.name for a in self.trained.activities)

    @property
    def free_parameters(self) -> dict:
        """The observation model's free parameters: name -> prior and dispersion sd."""
        return dict(self.observation_model.free_parameters)

    @property
    def marker_names(self) -> tuple[str, ...]:
        """The names of the 15 markers."""
        return MARKER_NAMES

    @property
    def markers_of(self) -> dict[str, tuple[int, ...]]:
        """For each node, the indices of the markers its subtree moves."""
        return dict(self.node_markers)

    def searchable(self, observation) -> dict:
        """Per node, may a search descend below it for ``observation``?  Not
        if one of its children moves only unobserved markers (§4.2)."""
        sets = self.markers_of
        out = {}
        for n in self.tree.names:
            ok = jnp.asarray(True)
            for c in self.tree.children(n):
                if sets[c]:
                    ok = ok & (jnp.sum(observation.mask[np.asarray(sets[c])]) > 0)
            out[n] = ok
        return out

    # ------------------------------------------------------------ conditionals

    def conditional(self, node: str, parent_latent, component=0):
        """Gaussian over ``node``'s latent given its parent's: (mean (q,), var (q,)).
        ``component`` is the activity, which matters only below the root."""
        parent = self.tree.parent(node)
        if parent is None:
            raise ValueError("the root has no parent: use log_root_prior or sample_roots")
        lo, hi = dict(self.slices)[node]
        x = jnp.asarray(parent_latent)
        if parent != self.tree.root:
            mu, var = predict(self.posteriors[parent], x)
            return mu[lo:hi], var[lo:hi]
        # Predict under every root and pick the activity's answer: with the
        # activity batched (one per particle), gathering a few outputs is far
        # cheaper than gathering each particle's copy of a root posterior.
        preds = [predict(self._root_posterior(a), x) for a in range(self.num_components)]
        mu = jnp.stack([p[0] for p in preds])[component]
        var = jnp.stack([p[1] for p in preds])[component]
        return mu[lo:hi], var[lo:hi]

    def pose_conditional(self, leaf: str, latent):
        """Gaussian over ``leaf``'s pose channels (degrees) given its latent."""
        return predict(self.posteriors[leaf], jnp.asarray(latent))

    def _root_posterior(self, activity) -> Posterior:
        return jax.tree.map(lambda v: v[activity], self.root_posterior)

    def log_root_prior(self, latent, activity):
        """Kernel density over the activity's training root latents."""
        X, mask, n = self.root_kde[activity], self.root_mask[activity], self.root_count[activity]
        h2 = self.root_bandwidth**2
        q = X.shape[-1]
        lp = -0.5 * jnp.sum((latent - X) ** 2, -1) / h2 - 0.5 * q * (LOG_2PI + jnp.log(h2))
        return jax.scipy.special.logsumexp(jnp.where(mask > 0, lp, -jnp.inf)) - jnp.log(n)

    def sample_roots(self, rng_key, num: int, sd):
        """``num`` draws from the root prior: an activity uniformly (each
        activity is one equally weighted mixture component, whatever its
        length), one of its training root latents uniformly, plus N(0, sd² I).
        Returns the latents (num, q) and their activities (num,).  The count of
        particles per activity is therefore multinomial with equal probabilities.

        When every activity has the same number of frames this is one uniform
        pick among all training root latents, and it is drawn that way (the
        random stream, and the published results, of equal-length models stay
        what they were)."""
        k_pick, k_noise = jax.random.split(rng_key)
        X = self.root_latents_all
        if len(set(self.root_sizes)) == 1:
            i = jax.random.randint(k_pick, (num,), 0, X.shape[0])
        else:
            k_act, k_frame = jax.random.split(k_pick)
            a = jax.random.randint(k_act, (num,), 0, len(self.root_sizes))
            sizes = jnp.asarray(self.root_sizes, jnp.int32)
            offsets = jnp.asarray(np.concatenate([[0], np.cumsum(self.root_sizes)[:-1]]), jnp.int32)
            frame = jnp.minimum((jax.random.uniform(k_frame, (num,)) * sizes[a]).astype(jnp.int32), sizes[a] - 1)
            i = offsets[a] + frame
        return X[i] + sd * jax.random.normal(k_noise, (num, X.shape[1])), self.root_activity_all[i]

    def _sample_root(self, rng_key, activity):
        """One draw from the activity's root prior (the kernel density)."""
        k1, k2 = jax.random.split(rng_key)
        X, n = self.root_kde[activity], self.root_count[activity]
        i = jax.random.randint(k1, (), 0, n.astype(jnp.int32))
        return X[i] + self.root_bandwidth * jax.random.normal(k2, X.shape[-1:])

    # ------------------------------------------------------------ the walk

    def walk(self, positions, components, visit, carry=None, *, batched: bool = False):
        """The one top-down traversal of the tree (see :mod:`samplers.base`).

        For every node below the root, parents first: ``mean, var =
        conditional(node, positions[parent], components)`` (vmapped over a
        leading particle axis when ``batched``), then ``positions[node], carry
        = visit(node, mean, var, positions, carry)``.  Returns ``(positions,
        carry)``.  Sampling, the log-prior and descending are this walk with
        another ``visit``; so are the APF's back-off and (through
        :meth:`sample`, which ``sample_prior`` calls) SMC's and emcee's initial draws.
        """
        cond = jax.vmap(self.conditional, in_axes=(None, 0, 0)) if batched else self.conditional
        out = dict(positions)
        for node in self.tree.names[1:]:
            mean, var = cond(node, out[self.tree.parent(node)], components)
            out[node], carry = visit(node, mean, var, out, carry)
        return out, carry

    def sample(self, rng_key, activity=0, *, from_node: str | None = None, position: dict | None = None) -> dict:
        """Ancestral sample given ``activity``.  From the root (default): the
        root latent from its prior, then every node from its conditional, then
        the observation model's free parameters from theirs.  With
        ``from_node`` and a ``position``, only the nodes below ``from_node``
        are redrawn."""
        tree = self.tree
        out = dict(position) if position is not None else self.empty_position()
        if from_node is None:
            rng_key, k_root, k_free = jax.random.split(rng_key, 3)
            out[tree.root] = self._sample_root(k_root, activity)
            out.update(self.observation_model.sample_prior(k_free))
        redraw = set(tree.subtree(from_node or tree.root)) - {from_node or tree.root}

        def visit(node, mean, var, pos, key):
            if node not in redraw:
                return pos[node], key
            key, sub = jax.random.split(key)
            return mean + jnp.sqrt(var) * jax.random.normal(sub, mean.shape), key

        return self.walk(out, activity, visit, rng_key)[0]

    def empty_position(self) -> dict:
        """A position of zero latents, ``{node: (q,)}`` for every node (no free parameters)."""
        return {n: jnp.zeros(self.latent_dim(n)) for n in self.tree.names}

    def descend(self, position: dict, activity=0, frontier=None) -> dict:
        """Replace every node strictly below ``frontier`` (default: the root) by
        the conditional mean given its parent, top-down."""
        frontier = {self.tree.root} if frontier is None else set(frontier)
        below = set()
        for f in frontier:
            below |= set(self.tree.subtree(f)) - {f}
        below -= frontier
        return self.walk(position, activity,
                         lambda node, mean, var, pos, c: (mean if node in below else pos[node], c))[0]

    def log_prior_given(self, position: dict, activity):
        """log p(root | activity) + Σ_nodes log N(node | conditional given parent)
        + the free parameters' log prior."""
        total = self.log_root_prior(position[self.tree.root], activity)
        _, total = self.walk(position, activity,
                             lambda node, mean, var, pos, acc: (pos[node], acc + _gauss_logpdf(pos[node], mean, var)),
                             total)
        return total + self.observation_model.log_prior(position)

    # ------------------------------------------------------------ backed-off targets

    def backed_off(self, depth: int, *, bandwidth: float | None = None):
        """This model with every edge into tree depth ``depth`` cut, so that
        any sampler can recombine body parts (:mod:`hgp_ppl.backed_off`):
        each node at that depth gets a kernel-density prior over its training
        latents (``bandwidth``, default the root's), the conditionals below it
        stay.  ``depth = 0`` is the model itself."""
        from .backed_off import BackedOff, check_depth

        if check_depth(self, depth) == 0:
            return self
        return BackedOff(self, depth, bandwidth)

    # ------------------------------------------------------------ the target (mixture over activities)

    def component(self, activity) -> ActivityTarget:
        """The target given ``activity`` (a Python or traced integer)."""
        return ActivityTarget(self, jnp.asarray(activity, jnp.int32))

    def sample_prior(self, rng_key) -> dict:
        """A draw from the mixture: an activity uniformly, then :meth:`sample`."""
        k_act, k = jax.random.split(rng_key)
        return self.sample(k, jax.random.randint(k_act, (), 0, self.num_components))

    def log_prior(self, position: dict):
        """The mixture's log prior: log (1/A) Σ_a p(position | a)."""
        per = jax.vmap(lambda a: self.log_prior_given(position, a))(jnp.arange(self.num_components))
        return jax.scipy.special.logsumexp(per) - jnp.log(self.num_components)

    def decode(self, position: dict):
        """Latents -> 50-D pose (degrees): each leaf's conditional mean."""
        means = [predict_mean(self.posteriors[leaf], jnp.asarray(position[leaf])) for leaf, _ in self.leaf_channels]
        # Pose entry i is entry order[i] of the leaves' outputs, concatenated
        # (a gather: a scatter per leaf runs element by element under vmap on CPU).
        order = np.argsort(np.concatenate([np.asarray(c, int) for _, c in self.leaf_channels]))
        return jnp.concatenate(means, -1)[..., order]

    def log_likelihood(self, position: dict, observation: Observation):
        """log p(observation | position): decode, kinematics, observation model."""
        return self.observation_model.log_likelihood(self.markers(self.decode(position)), observation, position)

    def logdensity(self, position: dict, observation: Observation):
        """log_prior + log_likelihood (the mixture's)."""
        return self.log_prior(position) + self.log_likelihood(position, observation)

    # ------------------------------------------------------------ training data

    def training_position(self, i: int) -> tuple[dict, int]:
        """The learned latents of training frame ``i`` (row of the stacked
        data) as a position, and its activity."""
        tr = self.trained
        a = next(k for k, act in enumerate(tr.activities) if act.rows[0] <= i < act.rows[1])
        t = {n: jnp.asarray(tr.latents[n][i]) for n in self.tree.names if n != self.tree.root}
        t[self.tree.root] = jnp.asarray(tr.root_latents[a][i - tr.activities[a].rows[0]])
        return t, a

    def training_markers(self):
        """Markers (N, 15, 3) of the training poses, the reference for reconstruction."""
        return self.markers_batch(jnp.asarray(self.trained.poses))

    def reconstruction_error_mm(self):
        """Per training frame: marker error of decoding its own learned latents."""
        from .metrics import marker_error_mm

        n = self.trained.poses.shape[0]
        positions = jax.tree.map(lambda *xs: jnp.stack(xs), *[self.training_position(i)[0] for i in range(n)])
        rec = jax.jit(jax.vmap(lambda m, t: m.markers(m.decode(t)), in_axes=(None, 0)))(self, positions)
        return marker_error_mm(rec, self.training_markers())


@jax.tree_util.register_pytree_node_class
class ActivityTarget(TreeComponentTarget):
    """The H-GPLVM given one activity: a plain target (see :mod:`samplers.base`)."""
