# State estimation under model mismatch (docs/estimation.md): 40 m circle, Ts 0.05, plant l_r
# 20 % short, each disturbance model. A constant bias explains the yaw-rate error or the
# direction-of-travel error of a wrong l_r, not both. Without the filter:
#   rmpc run circle_mismatch.yaml --set estimator.type=none --set controller.model=position
# Run: rmpc sweep model estimator.disturbance_model --spec circle_mismatch.yaml
name: estimation_circle_mismatch
description: "40 m circle, plant lr_scale 0.8: steady cross-track error per disturbance model"
controller:
  model: position
  ts: 0.05
  horizon: 20
  control_horizon: 5
reference:
  shape: circle
  radius: 40.0
plant:
  lr_scale: 0.8
estimator:
  type: kalman
  disturbance_model: input
sweep:
  model: [position, velocity]
  estimator.disturbance_model: [none, input, output]
