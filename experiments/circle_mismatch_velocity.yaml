# Offset-free check (docs/controllers.md, section 5): 40 m circle, Ts 0.05, plant l_r 20 % short.
# The velocity form removes the steady cross-track error; compare with --set controller.model=position.
name: circle_mismatch
description: "40 m circle with plant lr_scale 0.8: steady cross-track error"
controller:
  model: velocity
  ts: 0.05
  horizon: 20
  control_horizon: 5
reference:
  shape: circle
  radius: 40.0
plant:
  lr_scale: 0.8
