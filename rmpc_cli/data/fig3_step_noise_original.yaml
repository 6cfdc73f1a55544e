# Paper Fig. 3, "original" controller: the half-aggressive alpha 2.8 at Table 1 settings
# (Ts 0.2 s, p 10), step reference, Gaussian output noise of std 0.05 m on y.
name: fig3_step_noise_original
description: "Fig. 3: step with output noise 0.05, original controller (Ts 0.2, p 10)"
controller:
  model: weight_tuning
  ts: 0.2
  horizon: 10
  control_horizon: 5
  alpha: 2.8
reference:
  shape: step
  amplitude: 1.0
  t_step: 1.0
disturbance:
  output_noise_std: 0.05
  noise_on: [y]
  seed: 0
simulation:
  duration: 20.0
