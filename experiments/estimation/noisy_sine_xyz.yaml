# State estimation study (docs/estimation.md): 1 m sine at 0.1 Hz, Gaussian noise 0.05 on the measured x, y and psi, every controller with and without
# the Kalman filter, seeds 0..4. Run: rmpc sweep model estimator.type seed --spec noisy_sine_xyz.yaml
# Settings: the paper's revised controller (Ts 0.05 s, p 20, m 5) at alpha 1 (the baseline's;
# weight_tuning is the baseline with scaled weights, and alpha hardly matters here).
name: estimation_noisy_sine_xyz
description: "1 m sine at 0.1 Hz, Gaussian noise 0.05 on the measured x, y and psi: with and without the Kalman filter"
controller:
  model: position
  ts: 0.05
  horizon: 20
  control_horizon: 5
reference:
  shape: sine
  amplitude: 1.0
  frequency: 0.1
disturbance:
  output_noise_std: 0.05
  noise_on: [x, y, psi]
  seed: 0
estimator:
  type: kalman
simulation:
  duration: 20.0
sweep:
  model: [baseline, position, velocity]
  estimator.type: [none, kalman]
  seed: [0, 1, 2, 3, 4]
