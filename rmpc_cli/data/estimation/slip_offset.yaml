# `rmpc reproduce`'s offset-free experiment (docs/estimation.md, "The report"): a constant
# 0.01 rad bias on the plant's slip angle (crosswind, road crown) on a straight line (a step
# of 0 m), position with the Kalman filter, without and with the input (slip-bias)
# disturbance model. Every controller and model: experiments/estimation/slip_offset.yaml.
# Run alone: rmpc sweep estimator.disturbance_model --spec slip_offset.yaml
name: reproduce_estimation_slip_offset
description: "Straight line, slip offset 0.01 rad: position + kalman, disturbance model none vs input"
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
  estimator.disturbance_model: [none, input]
