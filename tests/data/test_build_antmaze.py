"""AntMaze play builder: a tiny controller run and two short episodes, resumable, in D4RL's layout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from prefmoe.cli.main import main
from prefmoe.data.antmaze_controller import (
    ControllerTask,
    TargetReachAnt,
    WaypointController,
    controller_obs,
    torso_up,
    torso_yaw,
)
from prefmoe.data.build_antmaze import (
    PRESETS,
    AntMazeBuildConfig,
    build_antmaze,
    play_episode,
    preset_config,
    waypoint_speed,
)
from prefmoe.data.dataset import OfflineDataset
from prefmoe.data.hdf5 import load_hdf5
from prefmoe.data.sac_snapshots import SACTrainConfig, TrainingRun
from prefmoe.data.summary import summarize
from prefmoe.envs.antmaze import GOAL_RADIUS, get_maze
from prefmoe.errors import PrefMoEError
from prefmoe.prefs.criteria import CRITERIA, dataset_domain, segment_criteria

# 300 SAC steps (100 random) in two chunks; two play episodes of 100 steps, one per chunk.
TINY = AntMazeBuildConfig(
    controller=ControllerTask(episode_steps=100),
    train=SACTrainConfig(total_steps=300, random_steps=100, eval_every=150, eval_episodes=1, net_arch=(32, 32)),
    transitions=200,
    episode_steps=100,
    restart_after_flip=2,  # the untrained controller flips; two steps on its back restart it
)
FIELDS = ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts")


class Killed(Exception):
    pass


def _kill_at(stage: str, chunk: int):
    def hook(s: str, k: int) -> None:
        if (s, k) == (stage, chunk):
            raise Killed

    return hook


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("straight")
    return build_antmaze("antmaze-medium-play", root / "amp.hdf5", TINY, progress=False, chunk_episodes=1)


def test_tiny_build_writes_the_d4rl_layout(built: Path) -> None:
    ds = load_hdf5(built)
    n = 200
    restarts = ds.metadata["n_flip_restarts"]
    assert (ds.n_transitions, ds.obs_dim, ds.act_dim, ds.n_episodes) == (n, 29, 8, 2 + restarts)
    assert ds.infos["goal"].shape == (n, 2) and ds.infos["waypoint"].shape == (n, 2)
    ends = np.flatnonzero(ds.timeouts)
    np.testing.assert_array_equal(ds.terminals, ds.rewards > 0)  # D4RL's goal terminals
    assert {99, 199} <= set(ends.tolist()) and len(ends) == 2 + restarts
    inner = np.flatnonzero(~ds.timeouts)
    np.testing.assert_array_equal(ds.next_observations[inner], ds.observations[inner + 1])
    for key in ("env_id", "task", "recipe", "recipe_id", "behaviour_algorithm", "gymnasium_version",
                "gymnasium_robotics_version", "controller_evals", "controller_step", "seed", "eval_goal_cell"):
        assert key in ds.metadata
    assert ds.metadata["eval_goal_cell"] == [6, 6] and ds.metadata["recipe_id"] == TINY.recipe_id()
    assert summarize(ds)["recipe_id"] == TINY.recipe_id()


def test_the_data_is_driven_by_the_snapshot_of_best_fresh_evaluation(built: Path) -> None:
    meta = load_hdf5(built).metadata
    returns = meta["controller_selection_returns"]
    assert len(returns) == len(meta["controller_evals"]) == TINY.train.n_chunks
    best = int(np.argmax(returns))
    assert meta["controller_step"] == meta["controller_evals"][best][0]
    assert meta["controller_eval_return"] == returns[best]
    run = TrainingRun(config=TINY.train, work_dir=Path(meta["controller_work_dir"]),
                      evals=[tuple(e) for e in meta["controller_evals"]])
    _, chunk, own = WaypointController.from_run(run, TINY.controller, get_maze("medium"), 0, episodes=0)
    assert own == [r for _, r in meta["controller_evals"]] and chunk == int(np.argmax(own))


def test_an_ant_on_its_back_ends_its_episode_and_play_goes_on_from_a_new_cell(built: Path) -> None:
    ds = load_hdf5(built)
    flips = [t for t in np.flatnonzero(ds.timeouts) if t not in (99, 199)]
    assert ds.metadata["n_flip_restarts"] == len(flips) > 0  # the untrained tiny controller does flip
    lie = TINY.restart_after_flip
    up = np.array([torso_up(o) for o in ds.next_observations])
    for t in flips:
        assert (up[t - lie + 1:t + 1] < 0.0).all()  # it lay on its back for `lie` steps, in the data
        assert torso_up(ds.observations[t + 1]) > 0.9  # a fresh reset: upright, elsewhere
        assert np.linalg.norm(ds.observations[t + 1, :2] - ds.next_observations[t, :2]) > 0.0


class _FlipsAtStep10:
    """A stand-in maze env whose ant lands on its back at step 10 of its first episode."""

    def __init__(self) -> None:
        self.t, self.resets = 0, 0

    def reset(self, seed: int, options: dict) -> tuple[np.ndarray, dict]:
        self.resets += 1
        return np.zeros(29), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.t += 1
        obs = np.zeros(29)
        if self.resets == 1 and self.t >= 10:
            obs[3:7] = [0.0, 1.0, 0.0, 0.0]  # half a turn about x
        return obs, 0.0, False, False, {"success": False}

    def set_goal(self, goal: np.ndarray) -> None:
        pass


@pytest.mark.parametrize("lie", [1, 5, None])
def test_a_flip_restarts_the_play_after_the_ant_has_lain_on_its_back(lie: int | None) -> None:
    config = AntMazeBuildConfig(transitions=100, episode_steps=100, restart_after_flip=lie)
    env = _FlipsAtStep10()  # on its back from the step with index 9 on
    out = play_episode(env, _StandStill(), get_maze("medium"), config, 0, 0)
    assert np.flatnonzero(out["timeouts"]).tolist() == ([99] if lie is None else [9 + lie - 1, 99])
    assert env.resets == (1 if lie is None else 2)
    assert (torso_up(out["next_observations"][-1]) < 0.0) is (lie is None)


def test_rewards_are_d4rls_evaluation_goal_indicator_of_the_next_state(built: Path) -> None:
    ds = load_hdf5(built)
    maze = get_maze("medium")
    near = np.linalg.norm(ds.next_observations[:, :2] - maze.cell_xy(maze.goal_cell), axis=1) <= GOAL_RADIUS
    np.testing.assert_array_equal(ds.rewards, near.astype(np.float32))
    np.testing.assert_array_equal(ds.infos["success"], near)


class _PassesTheGoal:
    """A stand-in maze env whose ant stands on the evaluation goal at steps 4-6 and walks on."""

    def __init__(self, goal_xy: np.ndarray) -> None:
        self.t, self.goal_xy = 0, goal_xy

    def reset(self, seed: int, options: dict) -> tuple[np.ndarray, dict]:
        return np.zeros(29), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.t += 1
        obs = np.zeros(29)
        obs[:2] = self.goal_xy if 4 <= self.t <= 6 else self.goal_xy + 3.0 + self.t
        return obs, 0.0, False, False, {"success": False}

    def set_goal(self, goal: np.ndarray) -> None:
        pass


@pytest.mark.parametrize("goal_terminals", [True, False])
def test_goal_steps_are_terminals_as_in_d4rl_and_the_episode_runs_on(goal_terminals: bool) -> None:
    maze = get_maze("medium")
    config = AntMazeBuildConfig(transitions=10, episode_steps=10, goal_terminals=goal_terminals)
    out = play_episode(_PassesTheGoal(maze.cell_xy(maze.goal_cell)), _StandStill(), maze, config, 0, 0)
    assert np.flatnonzero(out["rewards"]).tolist() == [3, 4, 5]  # the next state is on the goal
    assert np.flatnonzero(out["terminals"]).tolist() == ([3, 4, 5] if goal_terminals else [])
    ds = OfflineDataset(out["observations"], out["actions"], out["rewards"], out["next_observations"],
                        out["terminals"], out["timeouts"])
    assert ds.n_episodes == 1  # the ant walked on, so the terminals did not split the episode
    assert AntMazeBuildConfig().goal_terminals and PRESETS["cpu"].goal_terminals  # D4RL's layout by default


def test_goal_info_holds_the_commanded_play_goal(built: Path) -> None:
    ds = load_hdf5(built)
    maze = get_maze("medium")
    cells = {maze.xy_cell(g) for g in ds.infos["goal"]}
    assert cells <= set(maze.play_goal_cells)
    for i in range(ds.n_episodes):
        ep = ds.episode(i)
        changed = np.any(ep["infos/goal"][1:] != ep["infos/goal"][:-1], axis=1)
        np.testing.assert_array_equal(changed, ep["infos/goal_reached"][:-1])  # a new goal only after a reach
    start_cells = {maze.xy_cell(ds.observations[s, :2]) for s in ds.episode_starts}
    assert not start_cells & set(maze.play_goal_cells)


class _ReachAtStep3:
    """A stand-in maze env whose ant reaches the commanded goal at step 3 (an untrained controller never does)."""

    def __init__(self) -> None:
        self.t, self.goals = 0, []

    def reset(self, seed: int, options: dict) -> tuple[np.ndarray, dict]:
        self.goals.append(np.asarray(options["goal"]))
        return np.zeros(29), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.t += 1
        return np.zeros(29), 0.0, False, False, {"success": self.t == 3}

    def set_goal(self, goal: np.ndarray) -> None:
        self.goals.append(np.asarray(goal))


class _StandStill:
    def act(self, obs: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros(8), goal


@pytest.mark.parametrize("recommand", [True, False])
def test_reaching_the_commanded_goal_commands_another_goal_cell(recommand: bool) -> None:
    maze = get_maze("large")
    env = _ReachAtStep3()
    config = AntMazeBuildConfig(transitions=1000, episode_steps=10, new_goal_on_reach=recommand)
    ep = play_episode(env, _StandStill(), maze, config, seed=0, episode=0)
    goals = ep["infos/goal"]
    assert ep["infos/goal_reached"].tolist() == [t == 2 for t in range(10)]
    assert (goals[:3] == goals[0]).all() and (goals[3:] == goals[3]).all()
    assert (maze.xy_cell(goals[3]) != maze.xy_cell(goals[0])) == recommand
    assert {maze.xy_cell(g) for g in env.goals} <= set(maze.play_goal_cells)


def test_antmaze_crowd_criteria_compute_on_the_built_data(built: Path) -> None:
    ds = load_hdf5(built)
    assert dataset_domain(ds) == "antmaze"
    crit = segment_criteria(ds, ds.segment_starts(50)[::25], 50)
    assert crit.names == CRITERIA["antmaze"]
    assert crit.per_step.shape[1:] == (50, len(CRITERIA["antmaze"])) and np.isfinite(crit.per_step).all()
    progress = crit.names.index("goal_progress")
    assert np.abs(crit.totals[:, progress]).max() > 0  # the ant moves relative to its commanded goal


def test_killed_and_resumed_build_equals_the_uninterrupted_one(built: Path, tmp_path: Path) -> None:
    out = tmp_path / "amp.hdf5"
    with pytest.raises(Killed):
        build_antmaze("antmaze-medium-play", out, TINY, progress=False, chunk_episodes=1,
                      on_chunk=_kill_at("controller", 0))
    with pytest.raises(Killed):
        build_antmaze("antmaze-medium-play", out, TINY, progress=False, chunk_episodes=1,
                      on_chunk=_kill_at("play", 0))
    assert not out.exists()
    build_antmaze("antmaze-medium-play", out, TINY, progress=False, chunk_episodes=1)
    a, b = load_hdf5(built), load_hdf5(out)
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    for key in a.infos:
        np.testing.assert_array_equal(a.infos[key], b.infos[key])
    assert a.metadata["controller_evals"] == b.metadata["controller_evals"]
    assert [p.name for p in tmp_path.iterdir() if p.is_dir()] == [Path(a.metadata["controller_work_dir"]).name]


def _maze_obs(yaw: float) -> np.ndarray:
    """A 29-d maze observation at x-y (1, 2) whose torso is turned by `yaw` about the vertical axis."""
    obs = np.arange(29.0)
    obs[:2] = [1.0, 2.0]
    obs[3:7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]  # MuJoCo's (w, x, y, z)
    return obs


def test_controller_sees_the_target_relative_to_the_torso_not_its_xy() -> None:
    env = TargetReachAnt(ControllerTask())
    obs, _ = env.reset(seed=0)
    assert obs.shape == (29,)
    maze_obs = _maze_obs(0.0)
    np.testing.assert_allclose(controller_obs(maze_obs, np.array([10.0, 20.0])),
                               np.concatenate([maze_obs[2:], [9.0, 18.0]]))
    _, reward, _, _, _ = env.step(np.zeros(8))
    assert np.isfinite(reward)
    env.close()


@pytest.mark.parametrize("end_when_flipped", [False, True])
def test_an_ant_on_its_back_ends_the_episode_only_when_asked(end_when_flipped: bool) -> None:
    env = TargetReachAnt(ControllerTask(end_when_flipped=end_when_flipped))
    env.reset(seed=0)
    ant = env._ant
    qpos, qvel = ant.init_qpos.copy(), np.zeros(ant.model.nv)
    qpos[2], qpos[3:7] = 0.3, [0.0, 1.0, 0.0, 0.0]  # rolled half a turn about x: on its back, in Ant-v5's height range
    ant.set_state(qpos, qvel)
    assert torso_up(np.concatenate([qpos[:15], qvel[:14]])) == pytest.approx(-1.0)
    _, reward, terminated, _, _ = env.step(np.zeros(8))
    assert terminated is end_when_flipped
    assert (reward < 0.5) is end_when_flipped  # no healthy reward once ended (progress is ~0 for a still ant)
    env.close()


def test_later_controller_fields_at_their_old_value_keep_earlier_runs_folders() -> None:
    assert "end_when_flipped" not in ControllerTask().run_name()
    assert '"end_when_flipped": true' in ControllerTask(end_when_flipped=True).run_name()


def test_body_frame_puts_the_target_ahead_whatever_the_heading() -> None:
    for yaw in (0.5, np.pi / 2, -2.0, 3.0):
        maze_obs = _maze_obs(yaw)
        assert torso_yaw(maze_obs) == pytest.approx(yaw)
        ahead = maze_obs[:2] + 3.0 * np.array([np.cos(yaw), np.sin(yaw)])  # 3 m along the heading
        np.testing.assert_allclose(controller_obs(maze_obs, ahead)[-2:], [3.0, 0.0], atol=1e-12)
        left = maze_obs[:2] + 2.0 * np.array([-np.sin(yaw), np.cos(yaw)])  # 2 m to its left
        np.testing.assert_allclose(controller_obs(maze_obs, left)[-2:], [0.0, 2.0], atol=1e-12)
        np.testing.assert_allclose(controller_obs(maze_obs, ahead, frame="world")[-2:], ahead - maze_obs[:2])
    with pytest.raises(PrefMoEError, match="target_frame"):
        ControllerTask(target_frame="maze")


def test_presets_scale_up_to_the_papers_million_transitions() -> None:
    assert PRESETS["paper"].transitions == 1_000_000 and PRESETS["cpu"].transitions == 200_000
    assert PRESETS["smoke"].train.total_steps < PRESETS["cpu"].train.total_steps < PRESETS["paper"].train.total_steps
    cfg = preset_config("cpu", controller_steps=40_000, transitions=5_000, net_arch=(64, 64))
    assert (cfg.train.total_steps, cfg.transitions, cfg.train.net_arch) == (40_000, 5_000, (64, 64))
    assert cfg.recipe_id() != PRESETS["cpu"].recipe_id()


def test_bad_input_raises_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(PrefMoEError, match="not an AntMaze task"):
        build_antmaze("hopper-medium", tmp_path / "x.hdf5", TINY, progress=False)
    with pytest.raises(PrefMoEError, match="multiple of episode_steps"):
        AntMazeBuildConfig(transitions=1500)
    with pytest.raises(PrefMoEError, match="goal_noise"):
        AntMazeBuildConfig(goal_noise=3.0)
    with pytest.raises(PrefMoEError, match="restart_after_flip"):
        AntMazeBuildConfig(restart_after_flip=0)
    with pytest.raises(PrefMoEError, match="unknown AntMaze build preset"):
        preset_config("huge")
    with pytest.raises(PrefMoEError, match="chunk_episodes"):
        build_antmaze("antmaze-large-play", tmp_path / "x.hdf5", TINY, progress=False, chunk_episodes=0)
    with pytest.raises(PrefMoEError, match="target_radius"):
        ControllerTask(target_radius=0.1)
    assert not list(tmp_path.iterdir())


def test_cli_builds_antmaze_and_refuses_other_domains_options(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "aml.hdf5"
    # the smoke preset cut to one random-action chunk (no SAC updates) and one 1000-step episode: a few seconds
    assert main(["data", "build", "antmaze-large-play", "--preset", "smoke", "--controller-steps", "1000",
                 "--transitions", "1000", "--out", str(out), "--work-dir", str(tmp_path / "work"),
                 "--no-progress"]) == 0
    printed = capsys.readouterr().out
    restarts = load_hdf5(out).metadata["n_flip_restarts"]
    assert f"1000 transitions, {1 + restarts} episodes" in printed
    # random actions do not walk: the build says its controller failed
    assert load_hdf5(out).metadata["waypoint_speed"] < 0.2 and "did not learn to walk" in printed
    assert load_hdf5(out).metadata["task"] == "antmaze-large-play"
    assert main(["data", "build", "antmaze-large-play", "--episodes", "3", "--out", str(tmp_path / "y.hdf5")]) == 2
    assert "--episodes" in capsys.readouterr().err
    assert main(["data", "build", "hopper-medium", "--preset", "smoke", "--out", str(tmp_path / "z.hdf5")]) == 2
    assert "--preset" in capsys.readouterr().err


def test_summary_scores_an_antmaze_episode_100_if_it_reaches_the_goal_however_long_it_stays(built: Path) -> None:
    built_ds = load_hdf5(built)
    timeouts = np.zeros(built_ds.n_transitions, bool)
    timeouts[[99, 199]] = True  # two episodes of 100 steps, whatever flips the build restarted from
    ds = OfflineDataset(observations=built_ds.observations, actions=built_ds.actions, rewards=built_ds.rewards,
                        next_observations=built_ds.next_observations, terminals=built_ds.terminals,
                        timeouts=timeouts, infos=dict(built_ds.infos), metadata=built_ds.metadata)
    ds.infos["success"] = np.zeros(ds.n_transitions, np.float32)
    ds.infos["success"][150:190] = 1.0  # the second episode sits at the goal for 40 steps
    ds.rewards[:] = ds.infos["success"]
    s = summarize(ds)
    assert s["success_rate"] == 0.5 and s["n_successful_episodes"] == 1
    assert (s["normalized_score_min"], s["normalized_score_max"], s["normalized_score_mean"]) == (0.0, 100.0, 50.0)


def test_waypoint_speed_is_the_rate_of_closing_on_the_waypoint() -> None:
    steps = np.arange(10.0)[:, None]
    toward = np.hstack([0.05 * steps, np.zeros((10, 1))])  # 5 cm per step along x towards (3, 0)
    arrays = {"infos/waypoint": np.tile([3.0, 0.0], (10, 1)), "observations": np.hstack([toward, np.zeros((10, 27))]),
              "next_observations": np.hstack([toward + [0.05, 0.0], np.zeros((10, 27))])}
    assert waypoint_speed(arrays, dt=0.05) == pytest.approx(1.0)
    arrays["next_observations"] = arrays["observations"].copy()  # standing still
    assert waypoint_speed(arrays, dt=0.05) == 0.0
