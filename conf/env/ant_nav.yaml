# AntNav: Ant-v5 torso to the goal (1, 1), 27-d observation (no contact forces).
# kwargs: goal, obs_include_rel_goal, task_seed.
# task_mode: fixed | per_seed | per_episode (per_episode appends the task to the observation).
# See docs/tasks.md.
name: ant_nav
id: RDR/AntNav-v0
# H = 1000, calibrated against Table II: docs/calibration.md
max_episode_steps: 1000
task_mode: fixed
kwargs: {}
