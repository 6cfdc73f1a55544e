# `rmpc reproduce`'s state-estimation experiment (docs/estimation.md, "The report"): the
# paper's noisy step (1 m at t = 1 s, Gaussian noise 0.05 on the measured y) for baseline,
# position and velocity, with and without the Kalman filter, seeds 0..2. Revised settings
# (Ts 0.05 s, p 20, m 5) at alpha 1. The full study (5 seeds, noise on x, y and psi too) is
# experiments/estimation/. Run alone: rmpc sweep model estimator.type seed --spec step_y.yaml
name: reproduce_estimation_step_y
description: "Noisy step (noise 0.05 on y): every controller with and without the Kalman filter"
controller:
  model: position
  ts: 0.05
  horizon: 20
  control_horizon: 5
reference:
  shape: step
  amplitude: 1.0
  t_step: 1.0
disturbance:
  output_noise_std: 0.05
  noise_on: [y]
  seed: 0
estimator:
  type: kalman
simulation:
  duration: 20.0
sweep:
  model: [baseline, position, velocity]
  estimator.type: [none, kalman]
  seed: [0, 1, 2]
