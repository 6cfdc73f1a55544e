# ISO 3888-1 double lane change at 10 m/s with the position controller (Ts 0.05 s, p 20, m 5).
name: dlc_position
description: "Double lane change (ISO 3888-1), position"
controller:
  model: position
  ts: 0.05
  horizon: 20
  control_horizon: 5
  alpha: 1.0
reference:
  shape: double_lane_change
  start: 20.0
  vehicle_width: 1.8
