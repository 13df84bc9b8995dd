"""The hierarchy as a declarative tree spec.

A tree has one ``root`` node (instantiated once per training activity), inner
nodes that model the concatenated latents of their children, and leaves that
own pose channels (through the bones they list).  The default CMU body tree is
Fig. 1 of the paper::

    root ─┬─ lower_body ─┬─ left_leg
          │              └─ right_leg
          ├─ abdomen
          └─ upper_body ─┬─ left_arm
                         ├─ head
                         └─ right_arm
"""

from __future__ import annotations

from dataclasses import dataclass

from .pose import LEAF_BONES


@dataclass(frozen=True)
class NodeSpec:
    """One node of a :class:`TreeSpec`: its ``name``, ``parent`` (None for the
    root), ``latent_dim`` q, and, for a leaf, the ``bones`` whose channels it owns."""

    name: str
    parent: str | None  # None for the root
    latent_dim: int = 2
    bones: tuple[str, ...] = ()  # leaves only: the bones whose channels they own


@dataclass(frozen=True)
class TreeSpec:
    """Nodes in top-down (breadth-first) order, the root first."""

    nodes: tuple[NodeSpec, ...]

    def __post_init__(self):
        names = [n.name for n in self.nodes]
        if len(set(names)) != len(names):
            raise ValueError(f"tree spec: duplicate node names in {names}")
        roots = [n.name for n in self.nodes if n.parent is None]
        if len(roots) != 1:
            raise ValueError(f"tree spec: expected exactly one root node, got {roots}")
        for n in self.nodes:
            if n.parent is not None and n.parent not in names:
                raise ValueError(f"tree spec: node {n.name!r} has unknown parent {n.parent!r}")
            if n.latent_dim < 1:
                raise ValueError(f"tree spec: node {n.name!r} needs latent_dim >= 1")
        for n in self.nodes:
            kids = self.children(n.name)
            if kids and n.bones:
                raise ValueError(f"tree spec: inner node {n.name!r} may not own bones")
            if not kids and not n.bones:
                raise ValueError(f"tree spec: leaf {n.name!r} owns no bones")
        bones = [b for n in self.nodes for b in n.bones]
        if len(set(bones)) != len(bones):
            raise ValueError("tree spec: a bone is owned by two leaves")
        # Breadth-first order, so parents always come before children.
        order = [self.root]
        for name in order:
            order.extend(self.children(name))
        if len(order) != len(names):
            raise ValueError("tree spec: some nodes are not reachable from the root")
        object.__setattr__(self, "nodes", tuple(self.node(n) for n in order))

    @property
    def root(self) -> str:
        """The root's name (the node with no parent)."""
        return next(n.name for n in self.nodes if n.parent is None)

    @property
    def names(self) -> tuple[str, ...]:
        """Every node's name, top-down (breadth-first), the root first."""
        return tuple(n.name for n in self.nodes)

    def node(self, name: str) -> NodeSpec:
        """The node named ``name``; a :class:`KeyError` if there is none."""
        for n in self.nodes:
            if n.name == name:
                return n
        raise KeyError(f"tree has no node {name!r}")

    def children(self, name: str) -> tuple[str, ...]:
        """The children of ``name``, in tree order (``()`` for a leaf)."""
        return tuple(n.name for n in self.nodes if n.parent == name)

    def parent(self, name: str) -> str | None:
        """The parent of ``name`` (None for the root); a :class:`KeyError` for an unknown node."""
        return self.node(name).parent

    def is_leaf(self, name: str) -> bool:
        """Whether ``name`` has no children."""
        return not self.children(name)

    @property
    def leaves(self) -> tuple[str, ...]:
        """The leaves' names, in tree order."""
        return tuple(n.name for n in self.nodes if not self.children(n.name))

    @property
    def inner(self) -> tuple[str, ...]:
        """The names of the nodes with children (the root included), in tree order."""
        return tuple(n.name for n in self.nodes if self.children(n.name))

    def depth(self, name: str) -> int:
        """The depth of ``name``: 0 for the root, 1 for its children, ..."""
        d = 0
        while (name := self.parent(name)) is not None:
            d += 1
        return d

    @property
    def num_levels(self) -> int:
        """The number of levels: 1 + the greatest depth."""
        return 1 + max(self.depth(n) for n in self.names)

    def level(self, depth: int) -> tuple[str, ...]:
        """The names of the nodes at ``depth``, in tree order."""
        return tuple(n for n in self.names if self.depth(n) == depth)

    def subtree(self, name: str) -> tuple[str, ...]:
        """``name`` and every node below it, breadth-first."""
        out = [name]
        for n in out:
            out.extend(self.children(n))
        return tuple(out)

    def leaves_below(self, name: str) -> tuple[str, ...]:
        """The leaves of the subtree at ``name`` (``(name,)`` for a leaf)."""
        return tuple(n for n in self.subtree(name) if self.is_leaf(n))

    def leaf_bones(self) -> dict[str, tuple[str, ...]]:
        """``{leaf: bones}`` for every node that owns bones."""
        return {n.name: n.bones for n in self.nodes if n.bones}

    def to_json(self) -> list[dict]:
        """The nodes as JSON: ``[{name, parent, latent_dim, bones}, ...]``, top-down."""
        return [{"name": n.name, "parent": n.parent, "latent_dim": n.latent_dim, "bones": list(n.bones)}
                for n in self.nodes]

    @classmethod
    def from_json(cls, items: list[dict]) -> TreeSpec:
        """The tree :meth:`to_json` wrote."""
        return cls(tuple(NodeSpec(d["name"], d["parent"], int(d["latent_dim"]), tuple(d["bones"]))
                         for d in items))


def cmu_tree(latent_dim: int = 2) -> TreeSpec:
    """Fig. 1: roots → {lower body, abdomen, upper body}; lower body → legs;
    upper body → {left arm, head, right arm}.  All latent spaces ``latent_dim``-D."""
    q = latent_dim
    return TreeSpec((
        NodeSpec("root", None, q),
        NodeSpec("lower_body", "root", q),
        NodeSpec("abdomen", "root", q, LEAF_BONES["abdomen"]),
        NodeSpec("upper_body", "root", q),
        NodeSpec("left_leg", "lower_body", q, LEAF_BONES["left_leg"]),
        NodeSpec("right_leg", "lower_body", q, LEAF_BONES["right_leg"]),
        NodeSpec("left_arm", "upper_body", q, LEAF_BONES["left_arm"]),
        NodeSpec("head", "upper_body", q, LEAF_BONES["head"]),
        NodeSpec("right_arm", "upper_body", q, LEAF_BONES["right_arm"]),
    ))


def tree_from_parents(parents: dict[str, str | None], leaf_bones: dict[str, tuple[str, ...]],
                      latent_dim: int = 2) -> TreeSpec:
    """A user-defined tree from ``{node: parent}`` and ``{leaf: bones}``."""
    return TreeSpec(tuple(NodeSpec(n, p, latent_dim, tuple(leaf_bones.get(n, ()))) for n, p in parents.items()))
