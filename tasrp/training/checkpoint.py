"""Checkpoints of a whole training state pytree: flax msgpack of its leaves, written atomically.

The file holds the leaves in `jax.tree_util` order plus a fingerprint of every leaf's key path,
shape and dtype; `load_checkpoint` rebuilds the pytree on the structure of
a template (`like_state`, arrays or `jax.ShapeDtypeStruct`s) and refuses a file whose
fingerprint differs. PRNG key arrays (typed keys) are stored as their key data. No pickle.
A run's policy file (`tasrp.training.train.save_policy`) is this format of its PolicyParams.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

FORMAT = "tasrp-checkpoint-v1"


class CheckpointError(ValueError):
    """The checkpoint file is not one of ours or does not match the expected state."""


def _is_key(leaf: Any) -> bool:
    return jnp.issubdtype(getattr(leaf, "dtype", np.float32), jax.dtypes.prng_key)


def _leaf_signature(leaf: Any) -> str:
    if _is_key(leaf):
        return f"key<{jax.random.key_impl(leaf)}>{tuple(leaf.shape)}"
    return f"{np.dtype(leaf.dtype).str}{tuple(leaf.shape)}"


def fingerprint(state: Any) -> str:
    """sha256 of every leaf's key path, dtype and shape (stable across processes)."""
    leaves = jax.tree_util.tree_flatten_with_path(state)[0]
    text = ";".join(
        f"{jax.tree_util.keystr(path)}:{_leaf_signature(leaf)}" for path, leaf in leaves
    )
    return hashlib.sha256(text.encode()).hexdigest()


def state_to_bytes(state: Any) -> bytes:
    """Serialise a pytree of arrays to msgpack bytes."""
    leaves = jax.tree_util.tree_leaves(state)
    stored = [
        np.asarray(jax.random.key_data(leaf)) if _is_key(leaf) else np.asarray(leaf)
        for leaf in jax.device_get(leaves)
    ]
    payload = {
        "format": FORMAT,
        "fingerprint": fingerprint(state),
        "leaves": {str(i): leaf for i, leaf in enumerate(stored)},
    }
    return serialization.msgpack_serialize(payload)


def state_from_bytes(data: bytes, like_state: Any, what: str = "the training state") -> Any:
    """Inverse of `state_to_bytes` on the structure of `like_state` (`what` names it in the
    error on a mismatch)."""
    try:
        payload = serialization.msgpack_restore(data)
    except Exception as err:  # msgpack raises several unrelated types on garbage
        raise CheckpointError(f"not a msgpack checkpoint: {err}") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"not a {FORMAT} file")
    expected = fingerprint(like_state)
    if payload["fingerprint"] != expected:
        raise CheckpointError(
            f"checkpoint does not match {what} (different algorithm, sizes or "
            f"library versions): file {payload['fingerprint'][:12]}, expected {expected[:12]}"
        )
    template, treedef = jax.tree_util.tree_flatten(like_state)
    stored = payload["leaves"]
    leaves = []
    for i, like in enumerate(template):
        value = np.asarray(stored[str(i)])
        if _is_key(like):
            leaves.append(jax.random.wrap_key_data(value, impl=jax.random.key_impl(like)))
        else:
            leaves.append(jnp.asarray(value, dtype=like.dtype))
    return jax.tree_util.tree_unflatten(treedef, leaves)


def save_checkpoint(path: str | os.PathLike[str], state: Any) -> Path:
    """Write `state` to `path` atomically (temp file in the same folder, fsync, os.replace)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = state_to_bytes(state)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def load_checkpoint(
    path: str | os.PathLike[str], like_state: Any, what: str = "the training state"
) -> Any:
    """Read a checkpoint written by `save_checkpoint` onto the structure of `like_state`."""
    return state_from_bytes(Path(path).read_bytes(), like_state, what)
