"""D4RL's AntMaze on gymnasium-robotics: the medium and large mazes, D4RL's observation, its evaluation task.

Maze and ant come from gymnasium-robotics 1.4 (`AntMaze_Medium-v5` / `AntMaze_Large-v5`: its MEDIUM_MAZE and
LARGE_MAZE maps, gymnasium's Ant-v5 model, 4 m cells). Their wall layouts are D4RL's BIG_MAZE and HARDEST_MAZE
cell for cell, and gymnasium-robotics' `*_DIVERSE_G` maps carry D4RL's reset cell `r` and goal cells `g` unchanged.
What this module takes from D4RL instead of gymnasium-robotics:

- observation: the ant's qpos[:15] and qvel[:14] (29-d, the torso x-y first); the goal is not in it
  (`info["goal"]` holds it), as in D4RL's `antmaze-*-v2` environments;
- evaluation: from the start cell (1, 1) to the goal cell (6, 6) on medium and (7, 9) on large, sparse reward 1
  within 0.5 of the goal (gymnasium-robotics uses 0.45), the episode ends there, 1000 steps at most
  (`make_env` adds the limit); reset noise as D4RL's ant: U(-0.1, 0.1) on qpos, N(0, 0.1^2) on qvel.

Cells. D4RL and gymnasium-robotics index the same nested list the same way: cell (row, col) is maze[row][col],
row 0 the top wall row, so D4RL's (1, 1) -> (6, 6) is (1, 1) -> (6, 6) here. Only the continuous frame differs:
D4RL puts the start cell at the origin with y growing with the row (x = 4 col - 4, y = 4 row - 4);
gymnasium-robotics centres the maze with y falling as the row grows (x = 4 (col + 0.5) - 2 W, y = 2 H -
4 (row + 0.5) for a maze of H rows and W columns). All x-y here are gymnasium-robotics' (`Maze.cell_xy`);
`Maze.d4rl_xy` maps them to D4RL's (a shift and a mirror in y). The ant is not D4RL's: gymnasium's Ant-v5 steps
0.05 s with gear 150 where D4RL's ant stepped 0.1 s with 30 N m motors, so 1000 steps are 50 s here, not 100 s.
"""

from __future__ import annotations

import functools
import os
from collections import deque
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from prefmoe.errors import PrefMoEError

GOAL_RADIUS = 0.5
"""Distance (m) of the torso x-y to the goal within which the goal counts as reached (D4RL's)."""

CELL_SIZE = 4.0
"""Side of one maze cell in metres (`maze_size_scaling` of both D4RL and gymnasium-robotics)."""

Cell = tuple[int, int]


@dataclass(frozen=True)
class Maze:
    """A maze: its walls, D4RL's evaluation cells and the hand-picked goal cells of D4RL's 'play' data."""

    name: str
    layout: tuple[tuple[int, ...], ...]
    """1 = wall, 0 = free; layout[row][col], row 0 at the top (as D4RL and gymnasium-robotics write it)."""
    start_cell: Cell
    """D4RL's reset cell `r` (evaluation start)."""
    goal_cell: Cell
    """The goal cell `g` of D4RL's evaluation map (BIG_MAZE_TEST / HARDEST_MAZE_TEST)."""
    play_goal_cells: tuple[Cell, ...]
    """The goal cells `g` of D4RL's data-collection map (BIG_MAZE / HARDEST_MAZE)."""

    @property
    def rows(self) -> int:
        return len(self.layout)

    @property
    def cols(self) -> int:
        return len(self.layout[0])

    @property
    def free_cells(self) -> tuple[Cell, ...]:
        return tuple((r, c) for r in range(self.rows) for c in range(self.cols) if self.layout[r][c] == 0)

    def is_free(self, cell: Cell) -> bool:
        r, c = cell
        return 0 <= r < self.rows and 0 <= c < self.cols and self.layout[r][c] == 0

    def cell_xy(self, cell: Cell) -> np.ndarray:
        """(2,) x-y of the cell's centre (gymnasium-robotics' `cell_rowcol_to_xy`)."""
        r, c = cell
        return np.array([(c + 0.5) * CELL_SIZE - self.cols * CELL_SIZE / 2,
                         self.rows * CELL_SIZE / 2 - (r + 0.5) * CELL_SIZE])

    def xy_cell(self, xy: np.ndarray) -> Cell:
        """The cell holding x-y (gymnasium-robotics' `cell_xy_to_rowcol`); it may be a wall or outside."""
        return (int(np.floor((self.rows * CELL_SIZE / 2 - xy[1]) / CELL_SIZE)),
                int(np.floor((xy[0] + self.cols * CELL_SIZE / 2) / CELL_SIZE)))

    def d4rl_xy(self, xy: np.ndarray) -> np.ndarray:
        """(..., 2) x-y in D4RL's frame (start cell centre at the origin, y growing with the row)."""
        xy = np.asarray(xy, dtype=np.float64)
        origin = self.cell_xy((1, 1))
        return np.stack([xy[..., 0] - origin[0], origin[1] - xy[..., 1]], axis=-1)

    def free_cell_of(self, xy: np.ndarray) -> Cell:
        """The free cell holding x-y, or the free cell whose centre is nearest (a torso pressed into a wall)."""
        cell = self.xy_cell(xy)
        if self.is_free(cell):
            return cell
        free = self.free_cells
        centres = np.stack([self.cell_xy(c) for c in free])  # (F, 2)
        return free[int(np.argmin(np.linalg.norm(centres - np.asarray(xy)[None, :2], axis=1)))]

    def cells_between(self, cell: Cell, goal_cell: Cell) -> int:
        """Steps from `cell` to `goal_cell` on a shortest path through free cells (BFS; 0 in the goal cell)."""
        return self._distances(cell, goal_cell)[cell]

    def next_cell(self, cell: Cell, goal_cell: Cell) -> Cell:
        """The neighbour of `cell` on a shortest path to `goal_cell` (BFS over free cells); the goal cell itself."""
        if cell == goal_cell:
            return cell
        dist = self._distances(cell, goal_cell)
        r, c = cell
        # fixed neighbour order (up, down, left, right) breaks ties the same way every time
        return min(((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)), key=lambda n: dist.get(n, 1 << 30))

    def _distances(self, cell: Cell, goal_cell: Cell) -> dict[Cell, int]:
        """BFS steps to `goal_cell` from every free cell; raises if `cell` has no path there."""
        dist = _bfs_distances(self.layout, goal_cell)
        if cell not in dist:
            raise PrefMoEError(f"maze {self.name}: no path from cell {cell} to cell {goal_cell}")
        return dist

    def waypoint(self, xy: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """(2,) where to walk next: the centre of the next cell towards `goal`, or `goal` in its own cell (D4RL)."""
        goal_cell = self.free_cell_of(goal)
        cell = self.free_cell_of(xy)
        if cell == goal_cell:
            return np.asarray(goal, dtype=np.float64)[:2].copy()
        return self.cell_xy(self.next_cell(cell, goal_cell))

    def check_cell(self, cell: Any, what: str) -> Cell:
        try:
            r, c = (int(v) for v in cell)
        except (TypeError, ValueError):
            raise PrefMoEError(f"maze {self.name}: {what} must be a (row, col) pair, got {cell!r}") from None
        if not self.is_free((r, c)):
            raise PrefMoEError(f"maze {self.name}: {what} {(r, c)} is a wall or outside the {self.rows}x{self.cols} "
                               f"maze; free cells are {list(self.free_cells)}")
        return r, c


@functools.lru_cache(maxsize=64)
def _bfs_distances(layout: tuple[tuple[int, ...], ...], goal: Cell) -> dict[Cell, int]:
    """Steps from every free cell to `goal` through free cells (4-neighbourhood)."""
    dist = {goal: 0}
    queue = deque([goal])
    while queue:
        r, c = queue.popleft()
        for n in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            if n not in dist and 0 <= n[0] < len(layout) and 0 <= n[1] < len(layout[0]) and layout[n[0]][n[1]] == 0:
                dist[n] = dist[(r, c)] + 1
                queue.append(n)
    return dist


def _given(options: dict[str, Any], key: str, default: Any) -> Any:
    value = options.get(key)
    return default if value is None else value


def _layout(grid: list[list[Any]]) -> tuple[tuple[int, ...], ...]:
    return tuple(tuple(1 if v == 1 else 0 for v in row) for row in grid)


@functools.cache
def mazes() -> dict[str, Maze]:
    """D4RL's two mazes by name, read from gymnasium-robotics' maps on first use (importing gymnasium-robotics
    prints a notice about its Adroit environments on stderr, so commands that never touch a maze do not)."""
    from gymnasium_robotics.envs.maze import maps

    return {
        "medium": Maze("medium", _layout(maps.MEDIUM_MAZE), start_cell=(1, 1), goal_cell=(6, 6),
                       play_goal_cells=((2, 6), (5, 1), (6, 5))),
        "large": Maze("large", _layout(maps.LARGE_MAZE), start_cell=(1, 1), goal_cell=(7, 9),
                      play_goal_cells=((1, 6), (3, 5), (3, 10), (5, 2), (7, 4), (7, 6), (7, 9))),
    }


def get_maze(name: str) -> Maze:
    if name not in mazes():
        raise PrefMoEError(f"unknown maze {name!r}; known: {', '.join(mazes())}")
    return mazes()[name]


def maze_of_task(task_name: str) -> Maze:
    """The maze of an AntMaze task name (`antmaze-medium-play` -> medium)."""
    parts = task_name.split("-")
    if len(parts) < 2 or parts[0] != "antmaze":
        raise PrefMoEError(f"task {task_name!r} is not an AntMaze task (antmaze-<maze>-<kind>)")
    return get_maze(parts[1])


class D4RLAntMaze(gym.Env):
    """The ant in a maze with D4RL's 29-d observation and sparse goal reward; see the module docstring.

    `reset(seed=..., options=...)` takes `start_cell` and either `goal_cell` or `goal` (an x-y); by default the
    maze's evaluation cells. `set_goal(xy)` commands another goal mid-episode (data collection). With
    `terminate_at_goal` the episode ends on reaching the goal (evaluation); without it the ant walks on.
    """

    metadata = {"render_modes": ["human", "rgb_array", "depth_array"], "render_fps": 20}
    _OPTIONS = frozenset({"start_cell", "goal_cell", "goal"})

    def __init__(self, maze: str | Maze = "medium", terminate_at_goal: bool = True, goal_noise: float = 0.0,
                 reset_noise: float = 0.1, render_mode: str | None = None) -> None:
        from gymnasium_robotics.envs.maze.ant_maze_v5 import AntMazeEnv

        self.maze = maze if isinstance(maze, Maze) else get_maze(maze)
        if goal_noise < 0 or reset_noise < 0:
            raise PrefMoEError(f"goal_noise and reset_noise must be >= 0, got {goal_noise} and {reset_noise}")
        self.terminate_at_goal = terminate_at_goal
        self.goal_noise = float(goal_noise)
        """Half-width (m) of the uniform jitter of a goal drawn from a goal cell (0: the cell's centre)."""
        self.reset_noise = float(reset_noise)
        grid = [list(row) for row in self.maze.layout]
        self._robotics = AntMazeEnv(maze_map=grid, render_mode=render_mode, continuing_task=True,
                                    reset_target=True, include_cfrc_ext_in_observation=False)
        with_path = getattr(self._robotics, "tmp_xml_file_path", None)
        if with_path and os.path.exists(with_path):
            os.remove(with_path)  # the model is loaded; gymnasium-robotics leaves one file per env in /tmp
        self._ant = self._robotics.ant_env
        self.render_mode = render_mode
        self.action_space = self._ant.action_space
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(29,), dtype=np.float64)
        self._goal = self.maze.cell_xy(self.maze.goal_cell)

    @property
    def dt(self) -> float:
        return float(self._ant.dt)

    @property
    def goal(self) -> np.ndarray:
        return self._goal.copy()

    @property
    def xy(self) -> np.ndarray:
        return self._ant.data.qpos[:2].copy()

    def _obs(self) -> np.ndarray:
        data = self._ant.data
        return np.concatenate([data.qpos[:15], data.qvel[:14]]).astype(np.float64)  # (29,)

    def set_goal(self, goal: np.ndarray) -> None:
        """Command the goal x-y (it must lie in a free cell)."""
        goal = np.asarray(goal, dtype=np.float64).reshape(-1)
        if goal.shape != (2,) or not np.isfinite(goal).all():
            raise PrefMoEError(f"maze {self.maze.name}: a goal is a finite x-y pair, got {goal!r}")
        self.maze.check_cell(self.maze.xy_cell(goal), f"goal {goal.tolist()} lies in cell")
        self._goal = goal.copy()
        self._robotics.goal = goal.copy()
        self._robotics.update_target_site_pos()

    def set_state(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """Put the ant at (qpos, qvel) (a teleport; tests use it) and return the new observation."""
        self._ant.set_state(np.asarray(qpos, dtype=np.float64), np.asarray(qvel, dtype=np.float64))
        return self._obs()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - self._OPTIONS)
        if unknown:
            raise PrefMoEError(f"D4RLAntMaze.reset: unknown option(s) {', '.join(unknown)}; known: "
                               f"{', '.join(sorted(self._OPTIONS))}")
        if options.get("goal") is not None and options.get("goal_cell") is not None:
            raise PrefMoEError("D4RLAntMaze.reset: give `goal` (an x-y) or `goal_cell`, not both")
        start = self.maze.check_cell(_given(options, "start_cell", self.maze.start_cell), "start_cell")
        jitter = self.np_random.uniform(-1.0, 1.0, size=2) * self.goal_noise  # drawn always: a stable stream
        if options.get("goal") is not None:
            goal = np.asarray(options["goal"], dtype=np.float64)
        else:
            goal_cell = self.maze.check_cell(_given(options, "goal_cell", self.maze.goal_cell), "goal_cell")
            goal = self.maze.cell_xy(goal_cell) + jitter
        self.set_goal(goal)
        model, data = self._ant.model, self._ant.data
        mujoco.mj_resetData(model, data)
        qpos = self._ant.init_qpos.copy()
        qpos[:2] = self.maze.cell_xy(start)
        qpos = qpos + self.np_random.uniform(-self.reset_noise, self.reset_noise, size=model.nq)
        qvel = self._ant.init_qvel + self.reset_noise * self.np_random.standard_normal(model.nv)
        obs = self.set_state(qpos, qvel)
        info = {"goal": self.goal, "success": bool(np.linalg.norm(obs[:2] - self._goal) <= GOAL_RADIUS),
                "start_cell": start}
        if self.render_mode == "human":
            self.render()
        return obs, info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self._ant.step(np.asarray(action, dtype=np.float64))  # Ant-v5's own reward and termination are unused
        obs = self._obs()
        distance = float(np.linalg.norm(obs[:2] - self._goal))
        success = distance <= GOAL_RADIUS
        info = {"goal": self.goal, "success": success, "goal_distance": distance}
        if self.render_mode == "human":
            self.render()
        return obs, float(success), bool(success and self.terminate_at_goal), False, info

    def render(self) -> Any:
        return self._robotics.render()

    def close(self) -> None:
        self._robotics.close()
