# NMPC study (docs/nmpc.md): velocity (incremental) form on the track, the double lane change
# and the figure-eight; with and without measurement noise (0.05 m on y), with and without an
# l_r mismatch (plant l_r 20% short), at Ts 0.05 and 0.2 (p 20, m 5 throughout).
# `rmpc run` runs the first point (track, no noise, no mismatch, Ts 0.05);
# `rmpc sweep reference.shape noise plant.lr_scale ts --spec THIS_FILE` runs the grid (24 runs).
name: nmpc_velocity
description: "NMPC study: velocity (incremental) form"
controller:
  model: velocity
  ts: 0.05
  horizon: 20
  control_horizon: 5
reference:
  shape: track
disturbance:
  output_noise_std: 0.0
  seed: 0
sweep:
  reference.shape: [track, double_lane_change, figure_eight]
  noise: [0.0, 0.05]
  plant.lr_scale: [1.0, 0.8]
  ts: [0.05, 0.2]
