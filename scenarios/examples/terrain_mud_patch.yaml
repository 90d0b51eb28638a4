# A terrain file for --terrain (see plant/files.py): slippery uneven ground from the start,
# mud from t = 30 s, a custom patch from t = 90 s, and a gravel box at 2 <= x <= 4 m.
base: slippery_uneven
schedule:
  - {t: 30.0, patch: mud}
  - {t: 90.0, patch: {slip_ratio: 0.1, yaw_slip: 0.05, lateral_drift: 0.0, rolling_resistance: 0.05, unevenness: 0.2}}
regions:
  - {x: [2.0, 4.0], y: [-1.0, 1.0], patch: gravel}
