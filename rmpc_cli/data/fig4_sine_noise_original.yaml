# Paper Fig. 4's comparison: the original controller (alpha 2.8, Ts 0.2 s, p 10) on the same
# noisy sine, which the paper reports the revised controller tracks significantly better.
name: fig4_sine_noise_original
description: "Fig. 4: sine with output noise 0.05, original controller (Ts 0.2, p 10)"
controller:
  model: weight_tuning
  ts: 0.2
  horizon: 10
  control_horizon: 5
  alpha: 2.8
reference:
  shape: sine
  amplitude: 1.0
  frequency: 0.1
disturbance:
  output_noise_std: 0.05
  seed: 0
simulation:
  duration: 20.0
