# Robustness study, one factor: measurement noise on y (m), no model mismatch.
# Every controller x every level x 20 seeds, on the ISO 3888-1 double lane change and the track.
# Run it alone:  rmpc study experiments/robustness/noise.yaml --workers 2
# (docs/robustness.md explains the layout and what is reported).
study:
  name: robust_noise
  seeds: 20
  controllers:                       # label -> controller settings, one line each
    baseline: {model: baseline}
    weight_tuning: {model: weight_tuning, alpha: 2.8}
    position: {model: position}
    velocity: {model: velocity}
    # nmpc: {model: nmpc}            # ADD once nmpc lands (issue 11)
  references:
    dlc: {shape: double_lane_change}
    track: {shape: track}
  factors:
    noise: [0.0, 0.02, 0.05, 0.1]      # disturbance.output_noise_std, m
    # estimator.type: [none, kalman] # ADD once the estimator lands (issue 10): with/without
spec:                                # what every run starts from (the paper's revised settings)
  controller: {ts: 0.05, horizon: 20, control_horizon: 5}

