# Paper Table 2 / Figs. 8-9: the baseline controller on the complete trajectory ('track',
# our documented stand-in for the paper's Fig. 9 path), revised settings Ts 0.05 s, p 20, m 5.
name: table2_baseline
description: "Table 2: baseline on the track (Ts 0.05, p 20, m 5), no disturbance"
controller:
  model: baseline
  ts: 0.05
  horizon: 20
  control_horizon: 5
  alpha: 1.0
reference:
  shape: track
