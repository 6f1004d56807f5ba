"""`feelworld-closed-loop`'s commands: each recipe value reaches the stock command that uses it,
the planners get the right checkpoint and cost, and stages are skipped only when finished."""

import json
import sys

import pytest

from lerobot_feelworld.eval import closed_loop as CL


def _pipe(tmp_path, **kw):
    recipe = CL.Recipe(**{**vars(CL.RECIPES["smoke"]), **kw})
    return CL.Pipeline("chip", tmp_path, recipe, list(CL.PLANNERS))


def _flags(argv):
    return dict(str(a).split("=", 1) for a in argv if str(a).startswith("--") and "=" in str(a))


def test_held_out_split_is_feelworld_pretrain_tactiles():
    assert CL.held_out(24, 0.17) == (list(range(20)), [20, 21, 22, 23])


def test_train_commands_share_data_and_seed_and_differ_in_ablation(tmp_path):
    pipe = _pipe(tmp_path, train_seed=77, train_steps=9, demo_episodes=8, val_fraction=0.25)
    flags = {a: _flags(pipe.train_argv(a, tmp_path / a)) for a in CL.ABLATIONS}
    for a, f in flags.items():
        assert f["--policy.ablation"] == a
        assert f["--seed"] == "77" and f["--steps"] == "9"
        assert json.loads(f["--dataset.episodes"]) == list(range(6))
        assert f["--dataset.root"] == str(tmp_path / "latents")
        assert f["--policy.planner_cost"] == CL.TRAIN_COST[a]
    assert (
        "--policy.tactile_encoder" in flags["full"] and "--policy.tactile_encoder" not in flags["visual_only"]
    )


def test_eval_commands_planner_checkpoint_cost_and_seeds(tmp_path):
    pipe = _pipe(tmp_path, eval_seed=4321, eval_episodes=7, cem_samples=33, episode_length=50, goal_schedule="every:5",
                 goal_budget=3)  # fmt: skip
    (tmp_path / "raw").mkdir()
    (tmp_path / "raw" / "sim_demos.json").write_text(
        json.dumps({"episodes": [{"episode": 0, "outcome": "missed"}, {"episode": 1, "outcome": "success"}]})
    )
    for planner, (ablation, cost) in CL.PLANNERS.items():
        if planner in ("oracle_latent", "contact_aware_demo"):
            continue  # their own test below
        argv = pipe.eval_argv(planner, tmp_path / f"eval_{planner}.tmp")
        f = _flags(argv)
        assert argv[:3] == [sys.executable, "-m", "lerobot.scripts.lerobot_eval"]
        assert f["--seed"] == "4321" and f["--eval.n_episodes"] == "7" and f["--env.episode_length"] == "50"
        assert f["--env.episode_log"].endswith("episodes.jsonl")
        if ablation is None:
            assert "--policy.path" not in f
            continue
        assert f["--policy.path"] == str(pipe.ckpt(ablation))
        assert f["--policy.planner_cost"] == cost
        assert f["--policy.cem_samples"] == "33"
        assert f["--env.goal_from_expert"] == "true" and "--policy.goal_dataset_root" not in f
        assert f["--env.goal_schedule"] == f["--policy.goal_schedule"] == "every:5" and f["--policy.goal_budget"] == "3"
        assert f["--policy.plan_trace_path"].endswith("plan_trace.jsonl")
    demo = _pipe(tmp_path, goal="demo")
    f = _flags(demo.eval_argv("contact_aware", tmp_path))
    assert f["--policy.goal_episode"] == "1"  # the first successful training demonstration
    assert "--env.goal_from_expert" not in f and "--env.goal_schedule" not in f
    assert f["--policy.goal_schedule"] == "every:3"  # the recipe's default, from the demo episode
    final = _flags(_pipe(tmp_path, goal_schedule="final").eval_argv("contact_aware", tmp_path))
    assert final["--policy.goal_schedule"] == "final" and "--env.goal_schedule" not in final
    assert _flags(pipe.eval_argv("expert", tmp_path))["--policy.type"] == "twin_expert"
    assert _flags(pipe.eval_argv("expert", tmp_path))["--env.expert_action"] == "true"
    assert _flags(pipe.eval_argv("random", tmp_path))["--policy.type"] == "random_actions"
    orc = _flags(_pipe(tmp_path, oracle_samples=10, oracle_iterations=3, oracle_horizon=5).eval_argv("oracle", tmp_path))
    assert orc["--policy.type"] == "twin_oracle" and orc["--env.twin_state"] == "true" and orc["--policy.task"] == "chip"
    assert (orc["--policy.cem_samples"], orc["--policy.cem_iterations"], orc["--policy.cem_horizon"]) == ("10", "3", "5")
    assert orc["--policy.goal_schedule"] == "every:3" and "--policy.path" not in orc


def test_ranking_stage_and_gates_reach_their_commands(tmp_path):
    pipe = _pipe(tmp_path, eval_seed=900, probe_seeds=3, probe_steps="4,9", probe_candidates=12, probe_top_k=3,
                 goal_schedule="every:5")  # fmt: skip
    argv = [str(a) for a in pipe.ranking_argv(tmp_path / "ranking.tmp")]
    assert argv[:3] == [sys.executable, "-m", "lerobot_feelworld.eval.ranking"]
    opt = dict(zip(argv[3::2], argv[4::2], strict=True))
    assert opt["--policy-path"] == str(pipe.ckpt("full")) and opt["--seeds"] == "900:903"
    assert opt["--steps"] == "4,9" and opt["--candidates"] == "12" and opt["--top-k"] == "3"
    assert opt["--out"] == str(tmp_path / "ranking.tmp" / "report.json")
    assert opt["--goal-schedule"] == "every:5"  # the planner's own subgoals
    off = [str(a) for a in pipe.offline_argv(tmp_path / "offline.tmp")]
    assert "--gates" in off
    assert off[off.index("--ranking-report") + 1] == f"full={tmp_path / 'ranking' / 'report.json'}"


def test_stage_runs_once_and_a_failed_stage_leaves_no_marker(tmp_path):
    pipe = _pipe(tmp_path)
    calls = []

    def build(tmp):
        calls.append(tmp)
        return [sys.executable, "-c", f"import pathlib; pathlib.Path({str(tmp)!r}).mkdir(); print('ran')"]

    pipe.stage("demo", build)
    pipe.stage("demo", build)
    assert len(calls) == 1 and (tmp_path / "demo" / CL.DONE).is_file()
    assert json.loads((tmp_path / "demo" / CL.DONE).read_text())["wall_s"] >= 0
    with pytest.raises(RuntimeError, match="stage bad failed"):
        pipe.stage("bad", lambda tmp: [sys.executable, "-c", "raise SystemExit(3)"])
    assert not (tmp_path / "bad").exists()
    # An interrupted attempt's leftovers are redone, not reused.
    (tmp_path / "again.tmp").mkdir()
    (tmp_path / "again.tmp" / "partial").write_text("x")
    pipe.stage("again", build)
    assert not (tmp_path / "again" / "partial").exists()


def test_in_place_stage_writes_into_its_folder_and_redoes_its_own_interrupted_attempt(tmp_path):
    pipe = _pipe(tmp_path)
    seen = []

    def build(tmp):
        seen.append(tmp)
        return [sys.executable, "-c", f"import pathlib; (pathlib.Path({str(tmp)!r}) / 'out').write_text('x')"]

    (tmp_path / "tac").mkdir()
    (tmp_path / "tac" / CL.STARTED).write_text("tac")  # an interrupted attempt of this tool
    (tmp_path / "tac" / "stale").write_text("x")
    pipe.stage("tac", build, in_place=True)
    assert seen == [tmp_path / "tac"]
    assert (tmp_path / "tac" / "out").is_file() and (tmp_path / "tac" / CL.DONE).is_file()
    assert not (tmp_path / "tac" / "stale").exists() and not (tmp_path / "tac" / CL.STARTED).exists()
    # A folder this tool did not start is never removed.
    (tmp_path / "foreign").mkdir()
    with pytest.raises(RuntimeError, match="not written by this tool"):
        pipe.stage("foreign", build, in_place=True)


def test_recipe_policy_settings_take_the_policy_configs_names():
    """One name per knob: a recipe value that is a policy setting is `--policy.<field>`; the
    runner's own sizes keep their flags; the old `--cem-samples` spelling is refused."""
    from lerobot_feelworld.eval.closed_loop import parse_args, policy_knobs, recipe_from_args

    assert {"cem_samples", "cem_horizon", "n_context", "preset"} <= policy_knobs()
    assert "train_steps" not in policy_knobs() and "eval_episodes" not in policy_knobs()
    args = parse_args(["--task", "chip", "--out", "x", "--recipe", "smoke", "--policy.cem_samples=64",
                       "--policy.preset", "small", "--train-steps", "5"])  # fmt: skip
    r = recipe_from_args(args)
    assert (r.cem_samples, r.preset, r.train_steps) == (64, "small", 5)
    with pytest.raises(SystemExit):
        parse_args(["--task", "chip", "--out", "x", "--cem-samples", "64"])


def _summary(tmp_path, episodes):
    (tmp_path / "raw").mkdir(parents=True, exist_ok=True)
    (tmp_path / "raw" / "sim_demos.json").write_text(json.dumps({"episodes": episodes}))


def test_latent_oracle_plans_through_the_twin_with_the_full_models_cost(tmp_path):
    pipe = _pipe(tmp_path, eval_episodes=7, oracle_latent_episodes=3, oracle_samples=10, oracle_iterations=3,
                 oracle_horizon=5, image_size=40, goal_budget=2)  # fmt: skip
    f = _flags(pipe.eval_argv("oracle_latent", tmp_path / "eval_oracle_latent.tmp"))
    assert f["--policy.type"] == "twin_oracle" and f["--policy.cost"] == "latent"
    assert f["--policy.checkpoint"] == str(pipe.ckpt("full")) and f["--policy.image_size"] == "40"
    assert (f["--policy.cem_samples"], f["--policy.cem_iterations"], f["--policy.cem_horizon"]) == ("10", "3", "5")
    assert f["--policy.goal_budget"] == "2" and f["--env.twin_state"] == "true"
    assert f["--eval.n_episodes"] == "3"  # its own count, the first evaluation seeds
    assert _flags(pipe.eval_argv("oracle", tmp_path))["--eval.n_episodes"] == "7"
    assert "--policy.cost" not in _flags(pipe.eval_argv("oracle", tmp_path))
    assert _flags(_pipe(tmp_path, eval_episodes=2, oracle_latent_episodes=5).eval_argv("oracle_latent", tmp_path))[
        "--eval.n_episodes"
    ] == "2"
    # It renders and encodes every candidate: run only when asked for.
    args = CL.parse_args(["--task", "chip", "--out", "x"])
    assert "oracle_latent" not in args.planners and "contact_aware_demo" in args.planners


def test_demo_goal_row_takes_a_successful_training_demonstration_never_a_play_episode(tmp_path):
    pipe = _pipe(tmp_path, demo_episodes=8, val_fraction=0.25, goal_schedule="every:4")
    _summary(tmp_path, [
        {"episode": 0, "outcome": "success", "perturbation": "play"},
        {"episode": 1, "outcome": "missed", "perturbation": "weak"},
        {"episode": 2, "outcome": "success", "perturbation": "none"},
    ])  # fmt: skip
    f = _flags(pipe.eval_argv("contact_aware_demo", tmp_path / "eval.tmp"))
    assert f["--policy.goal_episode"] == "2" and f["--policy.goal_dataset_root"] == str(tmp_path / "dataset")
    assert f["--policy.goal_schedule"] == "every:4" and f["--policy.planner_cost"] == "contact_aware"
    assert f["--policy.path"] == str(pipe.ckpt("full"))
    assert "--env.goal_from_expert" not in f and "--env.goal_schedule" not in f
    # The expert goal of the other rows is unchanged.
    assert _flags(pipe.eval_argv("contact_aware", tmp_path))["--env.goal_from_expert"] == "true"
    _summary(tmp_path, [{"episode": 0, "outcome": "success", "perturbation": "play"}])
    with pytest.raises(RuntimeError, match="no successful training demonstration"):
        pipe.eval_argv("contact_aware_demo", tmp_path)


def _planned(tmp_path, monkeypatch, **kw):
    """The argv of every stage `run` would start, none of them run."""
    pipe = _pipe(tmp_path, **kw)
    _summary(tmp_path, [{"episode": 0, "outcome": "success", "perturbation": "none"}])
    seen = {}
    monkeypatch.setattr(pipe, "stage", lambda name, build, in_place=False: seen.setdefault(name, build(tmp_path / name)))
    monkeypatch.setattr(pipe, "report", lambda: None)
    pipe.run()
    return pipe, {k: [str(a) for a in v] for k, v in seen.items()}


def _opt(argv, flag):
    return argv[argv.index(flag) + 1]


def test_play_share_and_visual_pretraining_reach_their_commands(tmp_path, monkeypatch):
    pipe, argv = _planned(tmp_path, monkeypatch, play_share=0.4, visual_steps=17, visual_objective="sigreg",
                          demo_episodes=8, val_fraction=0.25, image_size=40, explore_share=0.3)  # fmt: skip
    assert _opt(argv["raw"], "--play-share") == "0.4"
    assert _opt(argv["raw"], "--explore-share") == "0.3"
    vis = argv["visual"]
    assert vis[:3] == [sys.executable, "-m", "lerobot_feelworld.eval.pretrain_visual"]
    assert _opt(vis, "--steps") == "17" and _opt(vis, "--objective") == "sigreg"
    assert _opt(vis, "--episodes") == "0,1,2,3,4,5"  # the training episodes only
    assert _opt(vis, "--dataset-root") == str(tmp_path / "dataset") and _opt(vis, "--preset") == "tiny"
    assert "--image-size" not in vis  # the preset's encoder input size, the one the policy encodes at
    assert list(argv).index("visual") < list(argv).index("latents")
    assert _opt(argv["latents"], "--vision-encoder") == str(tmp_path / "visual")
    for a in CL.ABLATIONS:
        assert _flags(argv[f"train_{a}"])["--policy.vision_encoder"] == str(tmp_path / "visual")
    # Off: no stage, the preset's encoder everywhere.
    _, off = _planned(tmp_path / "off", monkeypatch, visual_steps=0, play_share=0.0)
    assert "visual" not in off and "--vision-encoder" not in off["latents"]
    assert "--policy.vision_encoder" not in _flags(off["train_full"])
    assert _opt(off["raw"], "--play-share") == "0.0" and _opt(off["raw"], "--explore-share") == "0.0"


def test_visual_pool_grid_reaches_the_cache_the_trainings_and_the_visual_pretraining(tmp_path, monkeypatch):
    _, argv = _planned(tmp_path, monkeypatch, visual_pool_grid=4, visual_steps=3, visual_objective="sigreg")
    assert _opt(argv["latents"], "--visual-pool-grid") == "4"
    assert _opt(argv["visual"], "--pool-grid") == "4"
    for a in CL.ABLATIONS:
        assert _flags(argv[f"train_{a}"])["--policy.visual_pool_grid"] == "4"
    # 0 (the default): the preset's grid everywhere, no flag.
    _, off = _planned(tmp_path / "off", monkeypatch, visual_pool_grid=0, visual_steps=3)
    assert "--visual-pool-grid" not in off["latents"] and "--pool-grid" not in off["visual"]
    assert "--policy.visual_pool_grid" not in _flags(off["train_full"])
    # The command line takes it under the policy config's name.
    args = CL.parse_args(["--task", "chip", "--out", str(tmp_path), "--policy.visual_pool_grid", "4"])
    assert CL.recipe_from_args(args).visual_pool_grid == 4


def test_predict_residual_reaches_every_training_and_parses_as_a_boolean(tmp_path, monkeypatch):
    for value in (True, False):
        _, argv = _planned(tmp_path / str(value), monkeypatch, predict_residual=value)
        for a in CL.ABLATIONS:
            assert _flags(argv[f"train_{a}"])["--policy.predict_residual"] == str(value).lower()
    for text, want in (("false", False), ("true", True)):
        args = CL.parse_args(["--task", "chip", "--out", str(tmp_path), "--policy.predict_residual", text])
        assert CL.recipe_from_args(args).predict_residual is want
    with pytest.raises(SystemExit):
        CL.parse_args(["--task", "chip", "--out", str(tmp_path), "--policy.predict_residual", "maybe"])
    # A run made before the field existed trained absolute heads: it resumes only as such.
    old = {k: v for k, v in {"task": "chip", **vars(CL.RECIPES["smoke"])}.items() if k != "predict_residual"}
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "recipe.json").write_text(json.dumps(old))
    with pytest.raises(RuntimeError, match="predict_residual"):
        _planned(tmp_path / "old", monkeypatch)
    _planned(tmp_path / "old", monkeypatch, predict_residual=False)


def test_a_run_made_before_a_recipe_field_existed_resumes_and_a_changed_field_refuses(tmp_path, monkeypatch):
    recipe = {"task": "chip", **vars(CL.RECIPES["smoke"])}
    old = {k: v for k, v in recipe.items() if k not in ("play_share", "visual_steps", "visual_objective")}
    old_defaults = {"play_share": CL.Recipe().play_share, "visual_steps": CL.Recipe().visual_steps}
    tmp_path.mkdir(exist_ok=True)
    (tmp_path / "recipe.json").write_text(json.dumps(old))
    # The smoke recipe's play share and visual steps differ from the defaults: refused, named.
    with pytest.raises(RuntimeError, match="play_share"):
        _planned(tmp_path, monkeypatch)
    _planned(tmp_path, monkeypatch, **old_defaults)  # the defaults stand in for missing fields
    (tmp_path / "recipe.json").write_text(json.dumps(old))
    with pytest.raises(RuntimeError, match="train_steps: 2 -> 3"):
        _planned(tmp_path, monkeypatch, train_steps=3, **old_defaults)


def test_an_unknown_visual_objective_is_refused_before_any_stage_runs(tmp_path, monkeypatch):
    ran = []
    monkeypatch.setattr(CL.Pipeline, "run", lambda self: ran.append(self))
    out = tmp_path / "run"
    with pytest.raises(SystemExit, match=r"--visual-objective must be one of vjepa, sigreg, lewm, got 'jepa'"):
        CL.main(["--task", "chip", "--out", str(out), "--recipe", "smoke", "--visual-objective", "jepa"])
    assert not ran and not out.exists()
    CL.main(["--task", "chip", "--out", str(out), "--recipe", "smoke", "--visual-objective", "sigreg"])
    assert len(ran) == 1 and ran[0].r.visual_objective == "sigreg"


def test_conditioning_idm_and_rollout_length_reach_every_training(tmp_path):
    assert CL.RECIPES["cpu"].rollout_steps == CL.RECIPES["cpu"].cem_horizon  # R = H
    pipe = _pipe(tmp_path, action_conditioning="adaln", lambda_idm=0.3, rollout_steps=3)
    for a in CL.ABLATIONS:
        f = _flags(pipe.train_argv(a, tmp_path / a))
        assert f["--policy.action_conditioning"] == "adaln" and f["--policy.lambda_idm"] == "0.3"
        assert f["--policy.rollout_steps"] == "3"
