"""D4RL's AntMaze on gymnasium-robotics: layouts, 29-d observation, evaluation cells, sparse goal reward."""

from __future__ import annotations

import numpy as np
import pytest

from prefmoe.envs.antmaze import GOAL_RADIUS, D4RLAntMaze, get_maze, maze_of_task
from prefmoe.envs.factory import make_env
from prefmoe.envs.tasks import get_task
from prefmoe.errors import PrefMoEError

# D4RL's data-collection maps (d4rl/locomotion/maze_env.py), transcribed: # wall, r reset cell, g goal cell.
D4RL_BIG_MAZE = """
########
#r.##..#
#..#..g#
##...###
#..#...#
#g#..#.#
#...#g.#
########"""
D4RL_HARDEST_MAZE = """
############
#r...#g....#
#.##.#.#.#.#
#....g.#..g#
#.####.###.#
#.g#.#.....#
##.#.#.#.###
#..#g.g#.g.#
############"""


def _cells(text: str, char: str) -> list[tuple[int, int]]:
    rows = text.strip().splitlines()
    return [(r, c) for r, row in enumerate(rows) for c, ch in enumerate(row) if ch == char]


@pytest.fixture(scope="module")
def env() -> D4RLAntMaze:
    e = D4RLAntMaze("medium")
    yield e
    e.close()


@pytest.mark.parametrize(("name", "d4rl"), [("medium", D4RL_BIG_MAZE), ("large", D4RL_HARDEST_MAZE)])
def test_layouts_are_d4rls_with_its_reset_and_play_goal_cells(name: str, d4rl: str) -> None:
    maze = get_maze(name)
    walls = [(r, c) for r in range(maze.rows) for c in range(maze.cols) if maze.layout[r][c] == 1]
    assert walls == _cells(d4rl, "#")
    assert [maze.start_cell] == _cells(d4rl, "r")
    assert sorted(maze.play_goal_cells) == _cells(d4rl, "g")


def test_evaluation_cells_are_d4rls() -> None:
    assert (get_maze("medium").start_cell, get_maze("medium").goal_cell) == ((1, 1), (6, 6))
    assert (get_maze("large").start_cell, get_maze("large").goal_cell) == ((1, 1), (7, 9))
    assert maze_of_task("antmaze-large-play") is get_maze("large")


def test_d4rl_frame_puts_the_start_cell_at_the_origin_and_rows_along_y() -> None:
    m = get_maze("large")
    np.testing.assert_allclose(m.d4rl_xy(m.cell_xy((1, 1))), [0.0, 0.0])
    np.testing.assert_allclose(m.d4rl_xy(m.cell_xy(m.goal_cell)), [32.0, 24.0])  # D4RL: (4 col - 4, 4 row - 4)
    for cell in m.free_cells:
        assert m.xy_cell(m.cell_xy(cell)) == cell


def test_observation_is_qpos15_qvel14_with_the_torso_xy_first(env: D4RLAntMaze) -> None:
    obs, _ = env.reset(seed=0)
    assert obs.shape == (29,) and env.observation_space.shape == (29,)
    data = env._ant.data
    np.testing.assert_array_equal(obs, np.concatenate([data.qpos[:15], data.qvel[:14]]))
    np.testing.assert_array_equal(obs[:2], env.xy)
    obs, *_ = env.step(env.action_space.sample())
    np.testing.assert_array_equal(obs[:2], env.xy)


def test_goal_is_in_info_and_not_in_the_observation(env: D4RLAntMaze) -> None:
    maze = env.maze
    obs_a, info_a = env.reset(seed=5, options={"goal_cell": (6, 6)})
    obs_b, info_b = env.reset(seed=5, options={"goal_cell": (2, 6)})
    np.testing.assert_array_equal(obs_a, obs_b)  # same seed, another goal: the observation does not change
    np.testing.assert_allclose(info_a["goal"], maze.cell_xy((6, 6)))
    np.testing.assert_allclose(info_b["goal"], maze.cell_xy((2, 6)))
    _, _, _, _, info = env.step(np.zeros(8))
    np.testing.assert_allclose(info["goal"], maze.cell_xy((2, 6)))


@pytest.mark.parametrize("name", ["medium", "large"])
def test_evaluation_episode_starts_in_cell_1_1_with_the_goal_cells_centre(name: str) -> None:
    env = make_env(get_task(f"antmaze-{name}-play"))
    maze = env.unwrapped.maze
    for seed in range(3):
        obs, info = env.reset(seed=seed)
        assert maze.xy_cell(obs[:2]) == (1, 1)
        assert np.linalg.norm(obs[:2] - maze.cell_xy((1, 1))) <= 0.1 * np.sqrt(2)
        np.testing.assert_allclose(info["goal"], maze.cell_xy(maze.goal_cell))
        assert not info["success"]
    env.close()


def test_sparse_reward_and_success_within_half_a_metre_of_the_goal(env: D4RLAntMaze) -> None:
    obs, info = env.reset(seed=1)
    qvel = np.zeros(14)
    for offset, inside in ((0.2, True), (0.8, False)):
        qpos = env._ant.data.qpos.copy()
        qpos[:2] = info["goal"] + np.array([offset, 0.0])
        env.set_state(qpos, qvel)
        obs, reward, terminated, truncated, step_info = env.step(np.zeros(8))
        assert np.linalg.norm(obs[:2] - info["goal"]) == pytest.approx(step_info["goal_distance"])
        assert (step_info["goal_distance"] <= GOAL_RADIUS) == inside
        assert reward == float(inside) and step_info["success"] == inside and terminated == inside
        assert not truncated


def test_a_commanded_goal_is_rewarded_and_does_not_end_a_collection_episode() -> None:
    env = D4RLAntMaze("medium", terminate_at_goal=False)
    obs, _ = env.reset(seed=2)
    env.set_goal(obs[:2] + np.array([0.1, 0.0]))  # an arbitrary x-y in the start cell
    _, reward, terminated, _, info = env.step(np.zeros(8))
    assert reward == 1.0 and info["success"] and not terminated
    env.close()


def test_episodes_are_cut_at_1000_steps() -> None:
    env = make_env(get_task("antmaze-medium-play"))
    env.reset(seed=0)
    steps, truncated = 0, False
    while not truncated and steps < 1001:
        _, _, terminated, truncated, _ = env.step(np.zeros(8))
        steps += 1
        assert not terminated
    assert steps == 1000 and truncated
    env.close()


def test_seeded_resets_repeat_and_seeds_differ(env: D4RLAntMaze) -> None:
    a, _ = env.reset(seed=3)
    b, _ = env.reset(seed=3)
    c, _ = env.reset(seed=4)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_goal_noise_jitters_the_goal_within_its_cell() -> None:
    env = D4RLAntMaze("large", goal_noise=1.0)
    goals = np.stack([env.reset(seed=s)[1]["goal"] for s in range(5)])
    centre = env.maze.cell_xy(env.maze.goal_cell)
    assert np.abs(goals - centre).max() <= 1.0 and np.unique(goals[:, 0]).size == 5
    env.close()


def test_planner_walks_a_shortest_path_of_free_neighbours() -> None:
    maze = get_maze("medium")
    cell, path = maze.start_cell, [maze.start_cell]
    while cell != maze.goal_cell:
        nxt = maze.next_cell(cell, maze.goal_cell)
        assert maze.is_free(nxt) and abs(nxt[0] - cell[0]) + abs(nxt[1] - cell[1]) == 1
        cell = nxt
        path.append(cell)
    assert len(path) - 1 == 10  # (1,1) (2,1) (2,2) (3,2) (3,3) (3,4) (4,4) (4,5) (4,6) (5,6) (6,6)
    assert [maze.cells_between(c, maze.goal_cell) for c in path] == list(range(10, -1, -1))
    assert get_maze("large").cells_between(get_maze("large").start_cell, get_maze("large").goal_cell) == 14
    goal = maze.cell_xy(maze.goal_cell) + 0.7
    np.testing.assert_allclose(maze.waypoint(maze.cell_xy((5, 6)), goal), maze.cell_xy((6, 6)))
    np.testing.assert_allclose(maze.waypoint(maze.cell_xy((6, 6)) - 0.5, goal), goal)  # own cell: the goal itself


def test_bad_cells_options_and_goals_raise(env: D4RLAntMaze) -> None:
    with pytest.raises(PrefMoEError, match="wall"):
        env.reset(options={"start_cell": (0, 0)})
    with pytest.raises(PrefMoEError, match="wall"):
        env.reset(options={"goal_cell": (1, 3)})
    with pytest.raises(PrefMoEError, match="unknown option"):
        env.reset(options={"reset_cell": (1, 1)})
    with pytest.raises(PrefMoEError, match="not both"):
        env.reset(options={"goal_cell": (6, 6), "goal": [0.0, 0.0]})
    env.reset(seed=0)
    with pytest.raises(PrefMoEError, match="wall"):
        env.set_goal(env.maze.cell_xy((0, 0)))
    with pytest.raises(PrefMoEError, match="unknown maze"):
        D4RLAntMaze("umaze")
    with pytest.raises(PrefMoEError, match="not an AntMaze task"):
        maze_of_task("hopper-medium")
