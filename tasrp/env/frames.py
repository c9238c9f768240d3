"""Quaternion rotations between world and body frames (Eq. 5).

Quaternions are (w, x, y, z) and rotate body vectors into the world. R(q) of Eq. 5, which
maps world to body (`dp_b = R(q) dp`), is the transpose of `quat_to_matrix(q)`.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array


def quat_to_matrix(quat: Array) -> Array:
    """quat [..., 4] (w, x, y, z), any norm -> [..., 3, 3] body-to-world rotation matrix."""
    q = quat / jnp.linalg.norm(quat, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def world_to_body(rotation: Array, vec: Array) -> Array:
    """rotation [..., 3, 3] body-to-world, vec [..., K, 3] or [..., 3] world -> body (Eq. 5)."""
    if vec.ndim == rotation.ndim:  # [..., K, 3]: a set of vectors per rotation
        return jnp.einsum("...ji,...kj->...ki", rotation, vec)
    return jnp.einsum("...ji,...j->...i", rotation, vec)


def body_to_world(rotation: Array, vec: Array) -> Array:
    """rotation [..., 3, 3], vec [..., 3] in the body frame -> world frame."""
    return jnp.einsum("...ij,...j->...i", rotation, vec)
