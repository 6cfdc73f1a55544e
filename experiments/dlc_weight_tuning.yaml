# ISO 3888-1 double lane change at 10 m/s with the weight_tuning controller (Ts 0.05 s, p 20, m 5).
name: dlc_weight_tuning
description: "Double lane change (ISO 3888-1), weight_tuning"
controller:
  model: weight_tuning
  ts: 0.05
  horizon: 20
  control_horizon: 5
  alpha: 2.8
reference:
  shape: double_lane_change
  start: 20.0
  vehicle_width: 1.8
