# ReacherNav (the paper's ReacherPos): Reacher-v5 fingertip to the target (0.1, 0.1), no reset noise.
# kwargs: goal, task_seed.
# task_mode: fixed | per_seed | per_episode (the target is always in the observation).
# See docs/tasks.md.
name: reacher_nav
id: RDR/ReacherNav-v0
# H = 1000, calibrated against Table II: docs/calibration.md
max_episode_steps: 1000
task_mode: fixed
kwargs: {}
