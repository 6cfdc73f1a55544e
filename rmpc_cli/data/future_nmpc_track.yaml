# Paper VIII.A, future work: how does nonlinear MPC compare with successive linearization?
# nmpc (SQP to convergence on the Euler bicycle) against position (linearized along the shifted
# previous plan) and velocity on the track, revised settings Ts 0.05 s, p 20, m 5, with and
# without the paper's measurement noise (0.05 m on y). position/current is table2_position.
# `rmpc run` runs nmpc without noise; `rmpc reproduce` runs the grid of the sweep block.
name: future_nmpc_track
description: "Future work: nmpc vs successive linearization on the track (Ts 0.05, p 20, m 5)"
controller:
  model: nmpc
  linearize: trajectory     # used by position in the sweep; nmpc and velocity ignore it
  ts: 0.05
  horizon: 20
  control_horizon: 5
reference:
  shape: track
disturbance:
  output_noise_std: 0.0
  seed: 0
sweep:
  model: [position, velocity, nmpc]
  noise: [0.0, 0.05]
