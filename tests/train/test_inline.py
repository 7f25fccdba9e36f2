"""The inline trainer end to end on tiny budgets: run directory, resume, interruption, bad input."""

from __future__ import annotations

import json

import pytest
import torch

from coma_dist.loader import load_config
from coma_dist.service.process import cores
from coma_dist.train.inline import InlineTrainer, train_inline
from coma_dist.train.run_dir import load_checkpoint
from tests.helpers.optional import need

TINY = [
    "map=3m",
    "env.n_envs=4",
    "learner.batch_episodes=4",
    "eval.interval=400",
    "eval.episodes=4",
    "eval.final_episodes=6",
    "logging.checkpoint_interval=400",
    "logging.progress_interval_s=0",
]


def tiny_cfg(tmp_path, *extra):
    return load_config(None, [*TINY, f"run_dir={tmp_path / 'run'}", *extra])


def test_run_directory_is_complete(tmp_path):
    summary = train_inline(tiny_cfg(tmp_path, "t_max=600"), quiet=True)
    root = tmp_path / "run"
    for name in ("config.yaml", "metrics.jsonl", "curves.png", "summary.json"):
        assert (root / name).is_file(), name
    assert list((root / "checkpoints").glob("ckpt_*.pt"))
    records = [json.loads(line) for line in (root / "metrics.jsonl").read_text().splitlines()]
    kinds = {r["kind"] for r in records}
    assert kinds == {"train", "eval"}
    evals = [r for r in records if r["kind"] == "eval"]
    assert evals[-1]["final"] and not any(r["final"] for r in evals[:-1])
    train = [r for r in records if r["kind"] == "train"]
    assert all(r["t_env"] > 0 and 0 <= r["train_win_rate"] <= 1 for r in train)
    assert summary["env_steps"] >= 600 and summary["updates"] == len(train)
    assert json.loads((root / "summary.json").read_text())["env_steps"] == summary["env_steps"]
    assert load_config(root / "config.yaml").t_max == 600


@pytest.mark.parametrize("omp, expected", [("1", 1), ("3", 3), ("", None), ("many", None)])
def test_torch_threads_0_follows_omp_num_threads_else_every_core(tmp_path, monkeypatch, omp, expected):
    monkeypatch.setenv("OMP_NUM_THREADS", omp)
    before = torch.get_num_threads()
    try:
        InlineTrainer(tiny_cfg(tmp_path, "torch_threads=0"), quiet=True)
        assert torch.get_num_threads() == (expected or cores())
        InlineTrainer(tiny_cfg(tmp_path / "explicit", "torch_threads=2"), quiet=True)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_same_seed_same_run_and_resume_is_bit_exact(tmp_path):
    full = InlineTrainer(tiny_cfg(tmp_path / "a", "t_max=1200"), quiet=True)
    full.train()
    first = InlineTrainer(tiny_cfg(tmp_path / "b", "t_max=600"), quiet=True)
    first.train()
    resumed = InlineTrainer(tiny_cfg(tmp_path / "b", "t_max=1200"), quiet=True)
    resumed.resume()
    # resume continues the NEWEST checkpoint: replaying from an older one would reach the same end (every
    # RNG state is in it), so only the step it resumed at shows which one was loaded
    steps = [int(load_checkpoint(p)["counters"]["t_env"]) for p in first.run.list_checkpoints()]
    assert len(steps) >= 2 and max(steps) == first.t_env  # an older checkpoint to pick wrongly, and the final one
    assert (resumed.t_env, resumed.updates, resumed.episodes) == (first.t_env, first.updates, first.episodes)
    resumed.train()
    assert resumed.t_env == full.t_env and resumed.episodes == full.episodes
    for (name, p_full), (_, p_res) in zip(
        full.learner.actor.state_dict().items(), resumed.learner.actor.state_dict().items(), strict=True
    ):
        assert torch.equal(p_full, p_res), name
    for p_full, p_res in zip(full.learner.critic.parameters(), resumed.learner.critic.parameters(), strict=True):
        assert torch.equal(p_full, p_res)
    train_a = [r for r in full.run.read_metrics() if r["kind"] == "train"]
    train_b = [r for r in resumed.run.read_metrics() if r["kind"] == "train"]
    drop = ("steps_per_s",)
    assert [{k: v for k, v in r.items() if k not in drop} for r in train_a] == [
        {k: v for k, v in r.items() if k not in drop} for r in train_b
    ]


def test_a_run_killed_after_a_checkpoint_resumes_to_the_same_metrics_without_a_row_twice(tmp_path):
    """TINY checkpoints and tests at the same steps: the test's row comes after the checkpoint. A kill after it
    (the newer checkpoints gone) left that row in place and the resumed run, with the test still due, wrote it
    again (two identical eval rows at the checkpoint's step)."""
    full = InlineTrainer(tiny_cfg(tmp_path / "a", "t_max=800"), quiet=True)
    full.train()
    killed = InlineTrainer(tiny_cfg(tmp_path / "b", "t_max=800"), quiet=True)
    killed.train()
    oldest, *newer = killed.run.list_checkpoints()
    assert newer
    for path in newer:  # as if killed right after the oldest checkpoint's evaluation and the rows after it
        path.unlink()
    resumed = InlineTrainer(tiny_cfg(tmp_path / "b", "t_max=800"), quiet=True)
    resumed.resume()
    resumed.train()
    timeless = lambda rows: [{k: v for k, v in r.items() if k != "steps_per_s"} for r in rows]  # noqa: E731
    assert timeless(resumed.run.read_metrics()) == timeless(full.run.read_metrics())


def test_ctrl_c_saves_a_checkpoint(tmp_path, monkeypatch):
    trainer = InlineTrainer(tiny_cfg(tmp_path, "t_max=100000", "logging.checkpoint_interval=0"), quiet=True)
    calls = {"n": 0}
    original = trainer.learner.train

    def interrupt_on_third(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return original(*args, **kwargs)

    monkeypatch.setattr(trainer.learner, "train", interrupt_on_third)
    summary = trainer.train()
    assert summary["interrupted"] and summary["updates"] == 2
    ckpt = load_checkpoint(tmp_path / "run")
    assert int(ckpt["counters"]["updates"]) == 2


def test_persistent_nonfinite_loss_stops_cleanly_and_keeps_the_checkpoint(tmp_path, monkeypatch):
    trainer = InlineTrainer(tiny_cfg(tmp_path, "t_max=3000", "learner.max_nonfinite_updates=3"), quiet=True)
    trainer.train()  # a good run leaves a finite checkpoint
    before = load_checkpoint(tmp_path / "run")
    bad = InlineTrainer(tiny_cfg(tmp_path, "t_max=6000", "learner.max_nonfinite_updates=3"), quiet=True)
    bad.resume()
    original = bad.collector.collect

    def poisoned(*args, **kwargs):
        batch, stats = original(*args, **kwargs)
        batch.reward[:] = float("nan")
        return batch, stats

    monkeypatch.setattr(bad.collector, "collect", poisoned)
    summary = bad.train()
    assert summary["error"] and "non-finite" in summary["error"].lower()
    after = load_checkpoint(tmp_path / "run")
    for key, value in before["learner"]["actor"].items():
        assert torch.equal(value, after["learner"]["actor"][key])


MATRIX = ["env.name=matrix_game", "env.args.n_agents=2", "env.args.n_rounds=5", "env.args.luck=0"]


def test_resume_restarts_the_battles_of_an_env_that_saves_no_state(tmp_path):
    """The matrix game saves nothing: a resumed run must not continue its rows against a fresh env."""
    first = InlineTrainer(tiny_cfg(tmp_path, *MATRIX, "t_max=400"), quiet=True)
    first.train()
    for _ in range(2):  # the 5-round episodes all end together at a batch: stop two rounds into the next
        first.collector.step(0.1)
    first.save_checkpoint()
    saved = load_checkpoint(tmp_path / "run")["collector"]
    assert bool(saved["t"].any())  # the checkpoint caught battles mid-episode
    resumed = InlineTrainer(tiny_cfg(tmp_path, *MATRIX, "t_max=800"), quiet=True)
    resumed.resume()
    assert not resumed.collector.t.any() and not resumed.collector.ended.any()
    assert len(resumed.collector.finished) == len(saved["finished"])  # finished episodes are kept
    assert resumed.env.t.tolist() == [0] * resumed.env.n_envs  # and the env was reset to match
    resumed.train()
    assert resumed.t_env >= 800


def test_resume_with_a_third_party_env_continues_its_episode_counters(tmp_path):
    """Before the fix a gymnasium run's resume stepped an env with no episode until its rows overflowed."""
    need("lbforaging")
    gym_env = ["env.name=gymnasium", "env.args.id=Foraging-8x8-2p-1f-v3"]
    first = InlineTrainer(tiny_cfg(tmp_path, *gym_env, "t_max=300", "logging.checkpoint_interval=200"), quiet=True)
    first.train()
    counters = load_checkpoint(tmp_path / "run")["env"]["episode_index"]
    resumed = InlineTrainer(tiny_cfg(tmp_path, *gym_env, "t_max=700", "logging.checkpoint_interval=200"), quiet=True)
    resumed.resume()
    assert resumed.env.episode_index.tolist() == (counters + 1).tolist()  # next seeds, not the first ones again
    resumed.train()
    assert resumed.t_env >= 700 and resumed.episodes > first.episodes


def test_summary_line_shows_the_return_for_envs_without_wins():
    from coma_dist.train.summary import summary_line

    base = {
        "env_steps": 3287,
        "wall_s": 2.0,
        "env_steps_per_s": 1445.0,
        "curve_mode": "greedy",
        "final_win_rate": 0.0,
        "run_dir": "runs/x",
    }
    assert summary_line({**base, "final_return": 0.0551}) == (
        "done: 3,287 env steps in 2s (1,445/s); final greedy win rate 0.0, return 0.055; run dir runs/x"
    )
    assert ", return" not in summary_line({**base, "final_return": None})


def test_resume_with_settings_the_saved_state_depends_on_changed_is_one_clear_error(tmp_path):
    InlineTrainer(tiny_cfg(tmp_path, "t_max=400"), quiet=True).train()
    changed = InlineTrainer(tiny_cfg(tmp_path, "t_max=800", "env.n_envs=8", "actor.hidden_dim=32"), quiet=True)
    with pytest.raises(ValueError, match=r"actor.hidden_dim \(checkpoint 64, now 32\); env.n_envs \(checkpoint 4"):
        changed.resume()  # before, the collector's rows failed to broadcast [8] against [4] deep in numpy
    fine = InlineTrainer(tiny_cfg(tmp_path, "t_max=800", "learner.actor_lr=0.001"), quiet=True)
    fine.resume()  # budgets and learning rates may change
    fine.train()
    assert fine.t_env >= 800


def test_resume_with_another_eval_episodes_restarts_the_eval_battles(tmp_path):
    InlineTrainer(tiny_cfg(tmp_path, "t_max=600", "eval.interval=300"), quiet=True).train()
    resumed = InlineTrainer(tiny_cfg(tmp_path, "t_max=1200", "eval.interval=300", "eval.episodes=8"), quiet=True)
    resumed.resume()  # before: the 4 saved eval battles were written into an 8-battle env, then an IndexError
    resumed.train()
    evals = [r for r in resumed.run.read_metrics() if r["kind"] == "eval" and r["t_env"] > 600]
    assert evals and resumed.t_env >= 1200


@pytest.mark.parametrize("algo", ["qmix", "qtran_base", "maven"])  # vdn: qmix's learner class, the same state
def test_a_value_based_run_resumes_bit_exact_with_its_replay(tmp_path, algo):
    value = [f"algo={algo}", "value.batch_size=8", "value.buffer_size=64", "value.target_update_interval=16"]
    value += ["value.updates_per_batch=1"]
    full = InlineTrainer(tiny_cfg(tmp_path / "a", *value, "t_max=1200"), quiet=True)
    full.train()
    first = InlineTrainer(tiny_cfg(tmp_path / "b", *value, "t_max=600"), quiet=True)
    first.train()
    resumed = InlineTrainer(tiny_cfg(tmp_path / "b", *value, "t_max=1200"), quiet=True)
    resumed.resume()
    assert len(resumed.learner.replay) == len(first.learner.replay) > 8  # the replay came back with the run
    resumed.train()
    assert resumed.t_env == full.t_env and full.learner.counters["q_updates"] > 0
    maven = ("discrim",) if algo == "maven" else ()  # its noise policy is in the actor
    for name in ("actor", "mixer", "target_actor", "target_mixer", *maven):
        for p_full, p_res in zip(
            getattr(full.learner, name).parameters(), getattr(resumed.learner, name).parameters(), strict=True
        ):
            assert torch.equal(p_full, p_res), name
