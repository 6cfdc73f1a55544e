# Paper Fig. 4: sine reference with Gaussian output noise 0.05 m, revised controller
# (alpha 2.8, Ts 0.05 s, p 20). The paper does not give the sine; we use 1 m at 0.1 Hz.
name: fig4_sine_noise_revised
description: "Fig. 4: sine with output noise 0.05, revised controller (Ts 0.05, p 20)"
controller:
  model: weight_tuning
  ts: 0.05
  horizon: 20
  control_horizon: 5
  alpha: 2.8
reference:
  shape: sine
  amplitude: 1.0
  frequency: 0.1
  phase: 0.0
disturbance:
  output_noise_std: 0.05
  noise_on: [y]
  seed: 0
simulation:
  duration: 20.0
