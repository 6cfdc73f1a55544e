# Paper VIII.A, future work: what does weight tuning (alpha) do to the velocity model?
# The velocity form on the 1 m step at Table 1 settings (Ts 0.2 s, p 10, m 5, W_y 10, W_du 0.1,
# alpha_rule aggressive: W_y*alpha, W_du/alpha), with and without the paper's measurement
# noise (0.05 m on y). `rmpc run` runs alpha 1 without noise; `rmpc reproduce` runs the grid.
name: future_alpha_velocity
description: "Future work: alpha on the velocity model, 1 m step (Table 1 settings)"
controller:
  model: velocity
  ts: 0.2
  horizon: 10
  control_horizon: 5
  weights: {output: 10.0, input: 0.0, input_rate: 0.1}
  alpha: 1.0
reference:
  shape: step
  amplitude: 1.0
  t_step: 1.0
disturbance:
  output_noise_std: 0.0
  seed: 0
simulation:
  duration: 20.0
sweep:
  alpha: [0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.8, 5.0]
  noise: [0.0, 0.05]
