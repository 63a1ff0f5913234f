# 2DNav-v1: point mass from (0, 0) to the goal (0.25, 0.25); kwargs: goal, task_seed.
# task_mode: fixed | per_seed | per_episode (per_episode appends the task to the observation).
# See docs/tasks.md.
name: nav2d_v1
id: RDR/Nav2D-v1
# H = 1000, calibrated against Table II: docs/calibration.md
max_episode_steps: 1000
task_mode: fixed
kwargs: {}
