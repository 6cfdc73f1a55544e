# State estimation under a process disturbance (docs/estimation.md): a constant 0.01 rad bias
# on the plant's slip angle (crosswind, road crown) on a straight line (a step of 0 m).
# The input disturbance model (a slip-bias state) makes the controllers offset-free.
# Without the filter:
#   rmpc run slip_offset.yaml --set estimator.type=none --set estimator.disturbance_model=none
# Run: rmpc sweep model estimator.disturbance_model --spec slip_offset.yaml
name: estimation_slip_offset
description: "straight line, slip offset 0.01 rad: steady cross-track error per disturbance model"
controller:
  model: position
  ts: 0.05
  horizon: 20
  control_horizon: 5
reference:
  shape: step
  amplitude: 0.0
disturbance:
  slip_offset: 0.01
estimator:
  type: kalman
  disturbance_model: input
simulation:
  duration: 30.0
sweep:
  model: [baseline, position, velocity]
  estimator.disturbance_model: [none, input, output]
