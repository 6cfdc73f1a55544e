# Paper Fig. 2: step response of the weight-tuned linear MPC for several alpha,
# Table 1 defaults (Ts 0.2 s, p 10, m 5, W_u 0, W_du 0.1, W_y 10), no noise.
# `rmpc run` runs alpha 1; `rmpc sweep alpha --spec this-file` runs the sweep block.
name: fig2_step_alpha
description: "Fig. 2: step response for varying alpha (Table 1 settings, no disturbance)"
controller:
  model: weight_tuning
  ts: 0.2
  horizon: 10
  control_horizon: 5
  weights: {output: 10.0, input: 0.0, input_rate: 0.1}
  alpha: 1.0
reference:
  shape: step
  amplitude: 1.0
  t_step: 1.0
simulation:
  duration: 20.0
sweep:
  alpha: [0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.8, 5.0]
