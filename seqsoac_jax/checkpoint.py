"""Full-state checkpoints: everything a run needs to continue exactly where it stopped.

The whole `TrainState` pytree, leaf by leaf (parameters, optimiser states, target critics,
per-option replay, count table, env states, current options, RNG, counters, running episode
statistics) is saved with orbax, beside a JSON record of the config and the chunk index.
Restoring a checkpoint and going on gives the same result as a run that was never stopped
(tested on the toy task). Evaluation reads the networks alone (`load_networks`).

Beside the checkpoints, each save also writes the networks alone (`save_networks`: parameters
and target critics, a few MB against the checkpoints' GBs of replay buffers) to RUN/networks.
They travel with a run's record where the checkpoints cannot (a GPU host's disk), so that the
run can still be evaluated, rendered and checked under other physics elsewhere
(`experiments.evaluate` reads them when the run has no checkpoint); they cannot resume it.
"""

from __future__ import annotations

import json
import os
import shutil
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

META = "meta.json"
NETWORKS = "networks"  # RUN/networks/{networks.npz, meta.json}: the latest save's networks


def latest(run_dir: str) -> str | None:
    """The newest `ckpt_<chunk>` folder of a run, or None."""
    root = os.path.join(run_dir, "checkpoints")
    if not os.path.isdir(root):
        return None
    done = _complete(root)
    return os.path.join(root, done[-1]) if done else None


def _complete(root: str) -> list[str]:
    """The complete checkpoints (meta file written) in `root`, oldest first (names are
    zero-padded chunk numbers)."""
    names = sorted(d for d in os.listdir(root) if d.startswith("ckpt_"))
    return [d for d in names if os.path.exists(os.path.join(root, d, META))]


KEEP = 2  # checkpoints kept per run (each holds the replay buffers: GBs on a GPU run)


def save(run_dir: str, chunk: int, state: Any, config_json: str, keep: int = KEEP) -> str:
    """Write `state` after `chunk` chunks, then drop all but the newest `keep` checkpoints.

    The meta file is written last and marks a checkpoint complete; one being overwritten (the
    same chunk saved again) loses its meta file first, so a save cut short is never loaded.
    The arrays are saved as they are laid out: on several processes (multi-host) every process
    calls this, writes its own shards (orbax), and process 0 alone writes the meta file and
    prunes (the run folder must be on a filesystem every host sees)."""
    primary = jax.process_index() == 0
    path = os.path.abspath(os.path.join(run_dir, "checkpoints", f"ckpt_{chunk:08d}"))
    if primary and os.path.exists(os.path.join(path, META)):
        os.remove(os.path.join(path, META))
    _sync("before checkpoint")
    with ocp.StandardCheckpointer() as ckptr:
        ckptr.save(os.path.join(path, "state"), _payload(state), force=True)
        ckptr.wait_until_finished()
    if primary:
        with open(os.path.join(path, META), "w") as f:
            record = {"chunk": chunk, "config": json.loads(config_json), "layout": _layout(state)}
            json.dump(record, f, indent=2)
        _prune(os.path.dirname(path), keep)
    _sync("after checkpoint")
    return path


def _prune(root: str, keep: int) -> None:
    """Drop all but the newest `keep` complete checkpoints, and incomplete ones (a save cut
    short) older than the newest complete one; a meta file goes first, so that a removal cut
    short leaves no checkpoint that looks complete."""
    names = sorted(d for d in os.listdir(root) if d.startswith("ckpt_"))
    done = _complete(root)
    drop = set(done[: max(0, len(done) - keep)])
    if done:
        drop |= {d for d in names if d < done[-1] and d not in done}
    for d in sorted(drop):
        if os.path.exists(os.path.join(root, d, META)):
            os.remove(os.path.join(root, d, META))
        shutil.rmtree(os.path.join(root, d))


def _sync(name: str) -> None:
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)


# What a resume may change: the horizon (a run may go on for longer than first asked), and the
# step sizes and entropy weights (a run stopped by a NaN goes on from its last good checkpoint
# with, e.g., smaller learning rates or gradient clipping). None of them changes the state's
# structure: the rates are constants of the update, and the clipping adds an empty state.
# `Run.agent_overrides` is the record of which AgentConfig fields were given on the command line
# (for the plots' labels); the fields themselves are compared one by one.
MAY_CHANGE_ON_RESUME = (
    "Run.agent_overrides",
    "TrainConfig.total_steps",
    "AgentConfig.actor_lr",
    "AgentConfig.critic_lr",
    "AgentConfig.termination_lr",
    "AgentConfig.alpha",
    "AgentConfig.kappa",
    "AgentConfig.max_grad_norm",
)


# Fields added to the configs since runs were first recorded, with the value a run recorded
# before then trained with: such a run's config lacks them, and still resumes and evaluates.
ADDED_SINCE = {"AgentConfig.option_reward": "def7"}


def config_differences(saved: dict, now: dict) -> list[str]:
    """`section.field` names whose values differ, apart from the MAY_CHANGE_ON_RESUME ones (a
    field of ADDED_SINCE that `saved` lacks counts as its value there)."""

    def value(config: dict, sec: str, k: str):
        if k in config.get(sec, {}):
            return config[sec][k]
        return ADDED_SINCE.get(f"{sec}.{k}")

    return sorted(
        f"{sec}.{k}"
        for sec in set(saved) | set(now)
        for k in set(saved.get(sec, {})) | set(now.get(sec, {}))
        if value(saved, sec, k) != value(now, sec, k) and f"{sec}.{k}" not in MAY_CHANGE_ON_RESUME
    )


def _meta(path: str, config_json: str) -> dict:
    with open(os.path.join(path, META)) as f:
        meta = json.load(f)
    diff = config_differences(meta["config"], json.loads(config_json))
    if diff:
        raise ValueError(
            f"checkpoint {path} was written by another config (differs in: {', '.join(diff)})"
        )
    return meta


def load_networks(path: str, like: Any, config_json: str) -> tuple[dict, Any, int]:
    """(params, target_critic, chunk) of a checkpoint, read alone: the replay buffers (GBs on a
    GPU run) stay on disk. `like` is the run's TrainState structure (`jax.eval_shape` will do)."""
    meta = _meta(path, config_json)
    leaves, _ = jax.tree_util.tree_flatten_with_path(like)
    wanted = {"params", "target_critic"}
    target = {
        _key(i): np.zeros(x.shape, x.dtype)
        for i, (kp, x) in enumerate(leaves)
        if getattr(kp[0], "name", None) in wanted and np.prod(x.shape) > 0
    }
    ckptr = ocp.Checkpointer(ocp.PyTreeCheckpointHandler())
    saved = ckptr.restore(
        os.path.abspath(os.path.join(path, "state")),
        args=ocp.args.PyTreeRestore(
            item=target,
            restore_args={k: ocp.RestoreArgs(restore_type=np.ndarray) for k in target},
            partial_restore=True,
        ),
    )
    _, treedef = jax.tree.flatten(like)
    full = [
        jax.numpy.asarray(saved[_key(i)])
        if _key(i) in saved
        else (np.zeros(x.shape, x.dtype) if getattr(kp[0], "name", None) in wanted else None)
        for i, (kp, x) in enumerate(leaves)
    ]  # the rest of the state is never read: None
    ts = jax.tree.unflatten(treedef, full)
    return ts.params, ts.target_critic, int(meta["chunk"])


def load(path: str, like: Any, config_json: str) -> tuple[Any, int]:
    """Restore a checkpoint into the structure of `like` (arrays, or `jax.eval_shape` structs);
    refuse one of another config."""
    meta = _meta(path, config_json)
    if "layout" in meta and meta["layout"] != _layout(like):
        raise ValueError(
            f"checkpoint {path} holds a state of another layout than this code's (its leaves' "
            "shapes differ, e.g. an optimiser state of an older version): it cannot be resumed; "
            "its networks can still be evaluated"
        )
    target = {
        _key(i): _abstract(x) for i, x in enumerate(jax.tree.leaves(like)) if np.prod(x.shape) > 0
    }
    with ocp.StandardCheckpointer() as ckptr:
        saved = ckptr.restore(os.path.abspath(os.path.join(path, "state")), target)
    leaves, treedef = jax.tree.flatten(like)
    restored = [
        saved[_key(i)]
        if _key(i) in saved
        else (x if isinstance(x, jax.Array) else np.zeros(x.shape, x.dtype))  # zero-size leaves
        for i, x in enumerate(leaves)
    ]
    restored = [x if isinstance(x, jax.Array) else jax.numpy.asarray(x) for x in restored]
    return jax.tree.unflatten(treedef, restored), int(meta["chunk"])


def _layout(state: Any) -> list[list[int]]:
    """The shapes of a state's leaves, in order: what a restore needs to match."""
    return [list(np.shape(x)) for x in jax.tree.leaves(state)]


def _abstract(x):
    """The restore target of one leaf: laid out as `like`'s array is (sharded over the mesh, on
    several processes too), or a host array where `like` only gives a shape."""
    if isinstance(x, jax.Array):
        return jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding)
    return np.zeros(x.shape, x.dtype)


def _key(i: int) -> str:
    return f"leaf_{i:05d}"


def _payload(state: Any) -> dict[str, np.ndarray]:
    """The state's leaves by position, without the empty ones (orbax refuses zero-size arrays;
    MJX data has some, e.g. `act` of a model without actuator dynamics)."""
    leaves = jax.tree.leaves(state)
    return {_key(i): x for i, x in enumerate(leaves) if np.prod(np.shape(x)) > 0}


def save_networks(run_dir: str, chunk: int, networks: Any, config_json: str) -> str:
    """Write `networks` (host arrays: (params, target_critic)) after `chunk` chunks to
    RUN/networks, replacing the former ones; the meta file goes last, as a checkpoint's."""
    path = os.path.join(run_dir, NETWORKS)
    os.makedirs(path, exist_ok=True)
    if os.path.exists(os.path.join(path, META)):
        os.remove(os.path.join(path, META))
    arrays = {_key(i): np.asarray(x) for i, x in enumerate(jax.tree.leaves(networks))}
    record = {"chunk": chunk, "config": json.loads(config_json), "layout": _layout(networks)}
    # The arrays are on disk before a meta file can name them.
    _write_durably(os.path.join(path, "networks.npz"), "wb", lambda f: np.savez(f, **arrays))
    _write_durably(os.path.join(path, META), "w", lambda f: json.dump(record, f, indent=2))
    return path


def _write_durably(path: str, mode: str, write) -> None:
    """`write(file)` into a temporary file, synced to disk, renamed to `path`, and the rename
    synced too: a crash leaves the former file or the new one, never a part of it."""
    tmp = f"{path}.tmp"
    with open(tmp, mode) as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    folder = os.open(os.path.dirname(path), os.O_RDONLY)
    try:
        os.fsync(folder)
    finally:
        os.close(folder)


def saved_networks(run_dir: str) -> str | None:
    """RUN/networks if a complete `save_networks` is there, else None."""
    path = os.path.join(run_dir, NETWORKS)
    return path if os.path.exists(os.path.join(path, META)) else None


def load_run_networks(run_dir: str, like: Any, config_json: str) -> tuple[dict, Any, int]:
    """(params, target_critic, chunk) of a run: its latest checkpoint's (`load_networks`), or
    where it has none (a record that came back without them), its saved networks. `like` is
    the run's TrainState structure. FileNotFoundError if it has neither."""
    ckpt = latest(run_dir)
    if ckpt is not None:
        return load_networks(ckpt, like, config_json)
    saved = saved_networks(run_dir)
    if saved is None:
        raise FileNotFoundError(f"no checkpoint and no saved networks in {run_dir!r}")
    (params, target_critic), chunk = load_saved_networks(
        saved, (like.params, like.target_critic), config_json
    )
    return params, target_critic, chunk


def load_saved_networks(path: str, like: Any, config_json: str) -> tuple[Any, int]:
    """(networks, chunk) from a `save_networks` folder, in the structure of `like` ((params,
    target_critic), arrays or `jax.eval_shape` structs); refuse another config's or layout's."""
    meta = _meta(path, config_json)
    if meta["layout"] != _layout(like):
        raise ValueError(f"networks in {path} have another layout than this code's networks")
    with np.load(os.path.join(path, "networks.npz")) as saved:
        leaves = [jax.numpy.asarray(saved[_key(i)]) for i in range(len(jax.tree.leaves(like)))]
    return jax.tree.unflatten(jax.tree.structure(like), leaves), int(meta["chunk"])
