"""The skid-steer robot plant: model, terrain slip, sensors, EKF and the one plant interface."""
