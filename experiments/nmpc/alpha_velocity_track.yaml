# Alpha on the velocity model on the track at the revised settings (Ts 0.05 s, p 20, m 5),
# with and without the paper's measurement noise (0.05 m on y): the companion of
# experiments/paper/future_alpha_velocity.yaml (the 1 m step at Table 1 settings).
# `rmpc sweep alpha noise --spec THIS_FILE` runs the grid (16 runs).
name: nmpc_alpha_velocity_track
description: "Alpha on the velocity model, track (Ts 0.05, p 20, m 5)"
controller:
  model: velocity
  ts: 0.05
  horizon: 20
  control_horizon: 5
  alpha: 1.0
reference:
  shape: track
disturbance:
  output_noise_std: 0.0
  seed: 0
sweep:
  alpha: [0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.8, 5.0]
  noise: [0.0, 0.05]
