# Paper Table 2 / Figs. 8-9: the position controller on the complete trajectory ('track',
# our documented stand-in for the paper's Fig. 9 path), revised settings Ts 0.05 s, p 20, m 5.
name: table2_position
description: "Table 2: position on the track (Ts 0.05, p 20, m 5), no disturbance"
controller:
  model: position
  ts: 0.05
  horizon: 20
  control_horizon: 5
  alpha: 1.0
reference:
  shape: track
