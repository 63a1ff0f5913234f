# 2DNav-v2: point mass from (-0.5, -0.5) to (0.5, 0.5) around three discs (irl_cs layout).
# kwargs: layout (irl_cs | default), obstacle_penalty (>= 0), task_seed.
# task_mode: fixed | per_seed | per_episode (per_episode appends the task to the observation).
# See docs/tasks.md.
name: nav2d_v2
id: RDR/Nav2D-v2
# H = 1000, calibrated against Table II: docs/calibration.md
max_episode_steps: 1000
task_mode: fixed
kwargs: {}
