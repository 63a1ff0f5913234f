# @package _global_
# DARC's nu for this task, from the reference run.sh (dmksjfl/DARC @ 112ddf7).
algo:
  nu: 0.1
