"""The TF tree of a log, looked up like tf2: each transform at its own stamps, static ones timeless.

Every ``tf2_msgs/TFMessage`` (and ROS 1's ``tf/tfMessage``) topic is merged into one tree of
:class:`Link` objects, one per child frame.  A link is *static* when it comes from ``/tf_static``
or never changes on ``/tf`` (old ``static_transform_publisher`` nodes publish on ``/tf``, often
stamped ahead of their log time by their period): static links hold at any time.  A dynamic link is
interpolated between its two samples around the time asked for (translation linearly, rotation by
slerp) and held at its first / last sample outside them; how many lookups were held is counted so
that the notes can say it.

Poses are rows ``x y z qx qy qz qw``; ``compose(a, b)`` is ``a * b`` (b expressed in a's frame).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from deftrack_cli.model import FloatArray, IntArray

_BASE_NAMES = re.compile(r"(^|[_/\-.])(world|map|odom|base|base_link|root|origin|link_?0)$", re.IGNORECASE)
STATIC_TOLERANCE = 1e-9  # m and quaternion units: a /tf link that never changes more than this is static


@dataclass(frozen=True)
class Link:
    """One child frame: its parent, stamps (N,) sorted, transforms (N, 7), where it came from."""

    child: str
    parent: str
    t_ns: IntArray
    values: FloatArray
    topic: str
    static: bool
    from_static_topic: bool = False
    lead_s: float = 0.0  # largest stamp - log time of its messages (future-dated statics), s
    time_source: str = "header"


def looks_like_base(frame: str) -> bool:
    """A frame named like a robot's base or a world frame (``world``, ``base_link``, ``iiwa_link_0``, ...)."""
    return bool(_BASE_NAMES.search(frame.strip("/")))


def is_constant(values: FloatArray) -> bool:
    """All rows equal within :data:`STATIC_TOLERANCE` (a quaternion and its negative count as equal)."""
    if len(values) <= 1:
        return True
    quat = values[:, 3:7] * np.where(np.einsum("ij,j->i", values[:, 3:7], values[0, 3:7]) < 0, -1.0, 1.0)[:, None]
    return bool(np.ptp(values[:, 0:3], axis=0).max() <= STATIC_TOLERANCE) and \
        bool(np.ptp(quat, axis=0).max() <= STATIC_TOLERANCE)


@dataclass
class Tree:
    """Child frame -> :class:`Link`; frames without a link of their own are roots."""

    links: dict[str, Link] = field(default_factory=dict)

    @property
    def parents(self) -> dict[str, str]:
        return {c: link.parent for c, link in self.links.items()}

    def chain(self, frame: str) -> list[str]:
        """Frames from ``frame`` up to its root: [frame, parent, ..., root]."""
        out = [frame]
        while out[-1] in self.links and self.links[out[-1]].parent not in out:
            out.append(self.links[out[-1]].parent)
        return out

    def has(self, frame: str) -> bool:
        return frame in self.links or any(link.parent == frame for link in self.links.values())

    def root(self, frame: str) -> str:
        return self.chain(frame)[-1]

    def dynamic_links(self, frame: str) -> list[str]:
        """The links of ``frame``'s chain that move, from the frame up."""
        return [c for c in self.chain(frame)[:-1] if not self.links[c].static]

    def in_root(self, frame: str, t_ns: IntArray) -> tuple[FloatArray, int]:
        """Pose of ``frame`` in its root at ``t_ns`` (M,): (M, 7), and how many lookups were held."""
        out = np.tile([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], (len(t_ns), 1))
        held = 0
        for child in self.chain(frame)[:-1]:  # tool-side first: out = link * out
            link = self.links[child]
            values, outside = sample(link, t_ns)
            held += outside
            out = compose(values, out)
        return out, held

    def lookup(self, target: str, source: str, t_ns: IntArray) -> tuple[FloatArray, int] | None:
        """Pose of frame ``source`` in frame ``target`` at ``t_ns``; None when they are not connected."""
        if not (self.has(target) and self.has(source)) or self.root(target) != self.root(source):
            return None
        a, held_a = self.in_root(target, t_ns)
        b, held_b = self.in_root(source, t_ns)
        return compose(invert(a), b), held_a + held_b


def sample(link: Link, t_ns: IntArray) -> tuple[FloatArray, int]:
    """A link's transform at ``t_ns`` (M,): static held, dynamic interpolated (held outside its samples).

    Returns (M, 7) and the number of times outside the link's first..last stamp.
    """
    n = len(link.t_ns)
    if link.static or n == 1:
        return np.repeat(link.values[-1:], len(t_ns), axis=0), 0
    right = np.searchsorted(link.t_ns, t_ns, side="left").clip(1, n - 1)
    left = right - 1
    t0, t1 = link.t_ns[left], link.t_ns[right]
    span = np.maximum(t1 - t0, 1).astype(np.float64)
    u = np.clip((t_ns - t0).astype(np.float64) / span, 0.0, 1.0)
    outside = int(((t_ns < link.t_ns[0]) | (t_ns > link.t_ns[-1])).sum())
    v0, v1 = link.values[left], link.values[right]
    out = np.empty((len(t_ns), 7))
    out[:, 0:3] = v0[:, 0:3] + u[:, None] * (v1[:, 0:3] - v0[:, 0:3])
    out[:, 3:7] = slerp(v0[:, 3:7], v1[:, 3:7], u)
    return out, outside


def slerp(q0: FloatArray, q1: FloatArray, u: FloatArray) -> FloatArray:
    """Spherical interpolation of unit quaternions (M, 4) xyzw at fractions ``u`` (M,), shortest arc."""
    q0 = q0 / np.linalg.norm(q0, axis=1)[:, None]
    q1 = q1 / np.linalg.norm(q1, axis=1)[:, None]
    dot = np.einsum("ij,ij->i", q0, q1)
    q1 = np.where(dot[:, None] < 0, -q1, q1)
    dot = np.abs(dot).clip(0.0, 1.0)
    theta = np.arccos(dot)
    sin = np.sin(theta)
    near = sin < 1e-9
    safe = np.where(near, 1.0, sin)
    w0 = np.where(near, 1.0 - u, np.sin((1.0 - u) * theta) / safe)
    w1 = np.where(near, u, np.sin(u * theta) / safe)
    out: FloatArray = w0[:, None] * q0 + w1[:, None] * q1
    out /= np.linalg.norm(out, axis=1)[:, None]
    return out


def invert(pose: FloatArray) -> FloatArray:
    """Inverse transforms (N, 7): position −R(q)ᵀ·p, orientation q⁻¹ (the conjugate of the unit q)."""
    quat = pose[:, 3:7] / np.linalg.norm(pose[:, 3:7], axis=1)[:, None]
    conj = quat * np.array([-1.0, -1.0, -1.0, 1.0])
    zero = np.zeros((len(pose), 3))
    rotated = compose(np.concatenate([zero, conj], axis=1), np.concatenate([pose[:, 0:3], np.tile(
        [0.0, 0.0, 0.0, 1.0], (len(pose), 1))], axis=1))[:, 0:3]
    return np.concatenate([-rotated, conj], axis=1)


def compose(parent: FloatArray, child: FloatArray) -> FloatArray:
    """Poses (N, 7) x y z qx qy qz qw: ``parent * child`` (child expressed in the parent's frame)."""
    pn = np.sqrt(np.einsum("ij,ij->i", parent[:, 3:7], parent[:, 3:7]))
    cn = np.sqrt(np.einsum("ij,ij->i", child[:, 3:7], child[:, 3:7]))
    if len(pn) and (min(pn.min(), cn.min()) < 1e-12 or not np.isfinite(pn).all() or not np.isfinite(cn).all()):
        from scipy.spatial.transform import Rotation  # says what is wrong with such quaternions

        rot = Rotation.from_quat(parent[:, 3:7])
        out: FloatArray = np.concatenate([rot.apply(child[:, 0:3]) + parent[:, 0:3],
                                          (rot * Rotation.from_quat(child[:, 3:7])).as_quat()], axis=1)
        return out
    p = parent[:, 3:7] / pn[:, None]
    c = child[:, 3:7] / cn[:, None]
    u, w = p[:, 0:3], p[:, 3:4]
    v = child[:, 0:3]
    uv = np.cross(u, v)
    position = v + 2.0 * (w * uv + np.cross(u, uv)) + parent[:, 0:3]  # unit-quaternion rotation of v
    px, py, pz, pw = p.T
    cx, cy, cz, cw = c.T
    quat = np.stack([pw * cx + px * cw + py * cz - pz * cy,
                     pw * cy - px * cz + py * cw + pz * cx,
                     pw * cz + px * cy - py * cx + pz * cw,
                     pw * cw - px * cx - py * cy - pz * cz], axis=1)
    return np.concatenate([position, quat], axis=1)

