# Paper Fig. 3, "revised" controller: alpha 2.8 with Ts 0.05 s and p 20 (m 5 kept),
# step reference, Gaussian output noise of std 0.05 m on y.
name: fig3_step_noise_revised
description: "Fig. 3: step with output noise 0.05, revised controller (Ts 0.05, p 20)"
controller:
  model: weight_tuning
  ts: 0.05
  horizon: 20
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
