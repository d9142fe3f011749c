"""End-to-end: the options chain learns the toy task; a stopped and resumed run is the same run;
bad input is refused with a clear message before anything compiles."""

import json
import os

import jax
import numpy as np
import pytest

from envs.switches import Switches
from experiments.common import Args, build
from seqsoac_jax import checkpoint
from seqsoac_jax.config import AgentConfig, TrainConfig, to_json
from seqsoac_jax.evaluation import option_groups, option_use, progress
from seqsoac_jax.presets import switches_fast
from seqsoac_jax.train import Learner


def test_options_chain_learns_switches_in_chain_order():
    """≥ 90% of the maximum composite potential (3) in evaluation, options on their own subtask
    at ≥ 90% of the steps, on at least 2 of 3 seeds (vmapped in one program); on those seeds
    the learnt terminations end an option once its subtask is done (mean β ≥ 0.8) and hold it
    while it is on its subtask (≤ 0.3)."""
    learner = Learner(Switches(), switches_fast(), TrainConfig(num_envs=32, chunk_steps=100))
    ts = jax.jit(jax.vmap(learner.init))(jax.random.split(jax.random.PRNGKey(0), 3))
    chunk = jax.jit(jax.vmap(learner.chunk))
    for _ in range(45):
        ts, _ = chunk(ts)
    ev = jax.jit(jax.vmap(lambda p, t: learner.evaluate(p, t, jax.random.PRNGKey(9), 16)))
    traj = jax.device_get(ev(ts.params, ts.target_critic))
    max_pot = traj["max_potential"].mean(1)
    on_task = np.array(
        [
            option_use(learner.env.task, traj["option"][i], traj["stage_values"][i])[
                "on_task"
            ].mean()
            for i in range(3)
        ]
    )
    # How the chain hands over: β of the option in use at s' is high where its subtask group is
    # done (behind the progress) and low while it is on its own group's subtask.
    groups = option_groups(learner.env.task)[traj["option"]]
    prog = np.asarray(progress(learner.env.task, traj["next_stage_values"]))
    beta_done = np.array([traj["beta"][i][groups[i] < prog[i]].mean() for i in range(3)])
    beta_on = np.array([traj["beta"][i][groups[i] == prog[i]].mean() for i in range(3)])
    print("eval max potential per seed", max_pot, "on-task share", on_task)
    print("β where the option's subtask is done", beta_done, "while on it", beta_on)
    good = (max_pot >= 0.9 * 3.0) & (on_task >= 0.9)
    assert np.sum(good) >= 2
    assert np.all((beta_done[good] >= 0.8) & (beta_on[good] <= 0.3))


SMALL = AgentConfig(
    actor_hidden=(16,),
    critic_hidden=(16,),
    termination_hidden=(8,),
    batch_size=8,
    buffer_size=128,
    learning_starts=8,
)


def test_resume_gives_the_same_run(tmp_path):
    """Stopped after chunk 2 of 4 and resumed: the same state and metrics. Episodes of 5 steps
    and chunks of 4 put the stop inside an episode and the step-indexed auto-reset (t0) on both
    sides of it, as `experiments` runs it."""
    env = Switches(episode_length=5)
    learner = Learner(env, SMALL, TrainConfig(num_envs=4, chunk_steps=4, num_seeds=2))
    init = jax.jit(jax.vmap(learner.init))
    chunk = jax.jit(jax.vmap(learner.chunk, in_axes=(0, None)))
    t0 = lambda c: jax.numpy.int32(4 * c)  # noqa: E731
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    cfg = to_json(learner.agent, learner.train_cfg)

    straight = init(keys)
    for c in range(4):
        straight, m_straight = chunk(straight, t0(c))
        # The running episodes' max potential so far: what a chunk has before any episode ends.
        running = np.asarray(m_straight["train/running_max_task_potential"])
        np.testing.assert_allclose(running, np.asarray(straight.ep_max_potential).mean(-1))
        if c == 0:  # 4 steps into 5-step episodes: none has ended
            assert np.all(np.isnan(m_straight["train/max_task_potential"]))
            assert np.all(np.isfinite(running))
    assert np.all(np.asarray(m_straight["train/episodes"]) > 0)  # episodes ended after resuming

    stopped = init(keys)
    for c in range(2):
        stopped, _ = chunk(stopped, t0(c))
    path = checkpoint.save(str(tmp_path), 2, stopped, cfg)
    del stopped
    resumed, at = checkpoint.load(checkpoint.latest(str(tmp_path)), init(keys), cfg)
    assert at == 2 and path.endswith("ckpt_00000002")
    # The networks alone (what evaluation reads), from the structure of the state only.
    like = jax.eval_shape(init, keys)
    params, target, at = checkpoint.load_networks(path, like, cfg)
    assert at == 2
    for a, b in zip(
        jax.tree.leaves((params, target)),
        jax.tree.leaves((resumed.params, resumed.target_critic)),
        strict=True,
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # The networks saved alone (what comes back without the checkpoints): the same arrays; a
    # config other than the run's, or a save without its meta file, is refused.
    nets = (resumed.params, resumed.target_critic)
    folder = checkpoint.save_networks(str(tmp_path), 2, jax.device_get(nets), cfg)
    assert checkpoint.saved_networks(str(tmp_path)) == folder
    loaded, at = checkpoint.load_saved_networks(folder, (like.params, like.target_critic), cfg)
    assert at == 2
    for a, b in zip(jax.tree.leaves(loaded), jax.tree.leaves(nets), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    other = json.loads(cfg)
    other["AgentConfig"]["gamma"] = 0.5
    with pytest.raises(ValueError, match=r"another config \(differs in: AgentConfig\.gamma\)"):
        checkpoint.load_saved_networks(folder, (like.params, like.target_critic), json.dumps(other))
    os.remove(os.path.join(folder, checkpoint.META))
    assert checkpoint.saved_networks(str(tmp_path)) is None
    for c in range(2, 4):
        resumed, m_resumed = chunk(resumed, t0(c))

    for a, b in zip(jax.tree.leaves(straight), jax.tree.leaves(resumed), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    for k in m_straight:
        np.testing.assert_array_equal(np.asarray(m_straight[k]), np.asarray(m_resumed[k]))

    other = to_json(SMALL.__class__(**{**SMALL.__dict__, "batch_size": 16}), learner.train_cfg)
    with pytest.raises(ValueError, match=r"AgentConfig\.batch_size"):
        checkpoint.load(path, init(keys), other)


@pytest.mark.parametrize(
    "args, message",
    [
        (Args(agent="ppo"), "unknown agent 'ppo'"),
        (Args(num_envs=0), "num_envs must be positive"),
        (Args(override=("batch_size=500000",)), "larger than the buffer"),
        (Args(preset="nope"), "no preset 'nope'"),
        (Args(override=("batch_sise=5",)), "batch_sise"),
        (Args(override=("alpha=(1.0, 2.0)",), agent="options-chain"), "alpha has 2 entries"),
        (Args(override=("alpha=[1.0, 2.0]",)), "alpha has 2 entries"),  # a list is the tuple
        (Args(override=("buffer_size=1e5",)), r"buffer_size must be an integer, got 100000\.0"),
        (Args(override=("gamma=high",)), "gamma must be a number, got 'high'"),
        (Args(override=("max_grad_norm=-1",)), "max_grad_norm must be > 0 or None"),
        (Args(override=("learning_starts=999999",)), r"learning_starts must be in \[0, buffer"),
        (Args(override=("execution=sac",)), "is --agent, not an override"),
        (Args(agent="option-critic", override=("kappa=0.3",)), "option-critic has no termination"),
        (Args(agent="sac", override=("kappa=(0, 0.1)",)), "sac has no termination entropy"),
        (Args(override=("batch_size",)), "not of the form key=value"),
        (Args(checkpoint_every=0), "--checkpoint-every must be >= 1"),
        (Args(physics="fidelity"), "'switches' has no physics configs"),
        (Args(check_physics="fidelity"), "'switches' has no physics configs"),
        (Args(env_override=("speeed=0.2",)), r"unknown Switches settings \['speeed'\]"),
        (Args(env_override=("speed=-1",)), "SwitchesConfig.speed must be positive"),
        (Args(env_override=("physics=fast",)), "physics is --physics, not an --env-override"),
        (Args(env_override=("speed=fast",)), "Switches setting speed must be a number, got 'fast'"),
        (
            Args(env_override=("episode_length=True",)),
            "episode_length must be an integer, got True",
        ),
        (Args(env_override=("episode_length=8.5",)), "episode_length must be an integer, got 8.5"),
    ],
)
def test_bad_input_is_one_clear_error(args, message):
    with pytest.raises(SystemExit, match=message):
        build("switches", args)


def test_checkpoints_cut_short_are_never_loaded_and_are_pruned(tmp_path, monkeypatch):
    """A re-save of a chunk loses its meta file first (a save cut short is not loaded);
    incomplete checkpoints older than the newest complete one are pruned, and KEEP are kept."""
    import os

    state = {"w": np.arange(4.0), "n": np.int32(3)}
    run, cfg = str(tmp_path), '{"A": {}}'
    checkpoint.save(run, 1, state, cfg)
    checkpoint.save(run, 2, state, cfg)
    os.makedirs(os.path.join(run, "checkpoints", "ckpt_00000003", "state"))  # cut short
    assert checkpoint.latest(run).endswith("ckpt_00000002")

    def crash(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(checkpoint.ocp.StandardCheckpointer, "save", crash)
    with pytest.raises(OSError):
        checkpoint.save(run, 2, state, cfg)  # the same chunk again, cut short
    monkeypatch.undo()
    assert checkpoint.latest(run).endswith("ckpt_00000001")  # not the half-rewritten chunk 2

    checkpoint.save(run, 4, state, cfg)
    kept = sorted(os.listdir(os.path.join(run, "checkpoints")))
    assert kept == ["ckpt_00000001", "ckpt_00000004"]  # KEEP = 2 complete; 2 and 3 were cut short
    restored, chunk = checkpoint.load(checkpoint.latest(run), state, cfg)
    assert chunk == 4 and np.array_equal(np.asarray(restored["w"]), state["w"])


def test_a_checkpoint_of_another_state_layout_is_refused_by_name(tmp_path):
    """A state whose leaves changed shape (an optimiser state of an older version, say) is one
    clear error, not orbax's."""
    cfg = json.dumps({"Run": {"env": "switches"}})
    path = checkpoint.save(str(tmp_path), 1, {"a": np.zeros(3), "b": np.ones((2, 2))}, cfg)
    state, at = checkpoint.load(path, {"a": np.zeros(3), "b": np.ones((2, 2))}, cfg)
    assert at == 1 and np.asarray(state["b"]).sum() == 4
    with pytest.raises(ValueError, match="another layout"):
        checkpoint.load(path, {"a": np.zeros(4), "b": np.ones((2, 2))}, cfg)
